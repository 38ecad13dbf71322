"""Copy a pairwise SCA model with another smooth-minimum temperature τ (m).

The per-pair certified margins do not depend on τ (each pair's certificate is about its own
head), and Γ = smin_τ(ĥ_p − ε_p) ≤ min_p(ĥ_p − ε_p) for every τ, so the copy keeps them; an
aggregate certification of Γ (``certify``) is dropped, since it was for the old τ.

Usage: python tools/set_smooth_min_tau.py SRC.npz DST.npz TAU_M
"""

from __future__ import annotations

import sys

from boundary_learn.export.modelfile import read_model_file, write_model_file


def main(src: str, dst: str, tau: float) -> None:
    meta, arrays = read_model_file(src)
    if meta.get("form") != "pairwise" or not tau > 0:
        raise SystemExit("SRC must be a pairwise SCA model and TAU_M > 0")
    meta = {k: v for k, v in meta.items()
            if k not in ("array_sha256", "meta_sha256", "certification")}
    meta["pairwise"] = dict(meta["pairwise"], smooth_min_tau_m=float(tau))
    write_model_file(dst, arrays, meta)
    print(f"wrote {dst} (τ = {tau} m)")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
