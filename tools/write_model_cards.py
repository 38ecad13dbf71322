"""Write models/README.md from the shipped model files' own metadata (tools/write_model_cards.py)."""

from __future__ import annotations

from pathlib import Path

from boundary_learn.export.card import certification_table, model_card

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
D = "/work/data"  # where the datasets were generated (see datasets/README.md for the commands)
TEST = f"--uniform-test {D}/panda_sca_uniform_test --near-test {D}/panda_sca_boundary_test"

COMMANDS = {
    "panda_sca_pairwise.npz": [
        f"boundary-learn sample pairs --robot panda --n-uniform 400000 --n-focused 50000 --seed 0 "
        f"--workers 2 --out {D}/pairs/panda_train.npz",
        f"boundary-learn sample pairs --robot panda --n-uniform 100000 --n-focused 20000 --seed 1 "
        f"--workers 2 --out {D}/pairs/panda_test.npz",
        f"boundary-learn train sca-pairwise --data {D}/pairs/panda_train.npz "
        f"--out {D}/pairs/panda_pw_uncert.npz --arch 64,64 --steps 12000 --batch 2048 --seed 0 "
        "--tau 0.002",
        f"boundary-learn certify-pairs {D}/pairs/panda_pw_uncert.npz --data {D}/pairs/panda_test.npz "
        f"--out {D}/pairs/panda_pw_cert.npz --n-level 4000 --seed 0",
        "python tools/set_smooth_min_tau.py "  # τ = 5 mm: the pair margins do not depend on τ
        f"{D}/pairs/panda_pw_cert.npz {D}/pairs/panda_pw_tau5.npz 0.005",
        f"boundary-learn certify {D}/pairs/panda_pw_tau5.npz --n 5000 --n-search 2000 "
        "--n-uniform 20000 --n-near 5000 --seed 1 --out models/panda_sca_pairwise.npz",
    ],
    "ur5_sca_pairwise.npz": [
        f"boundary-learn sample pairs --robot ur5 --n-uniform 400000 --n-focused 50000 --seed 0 "
        f"--workers 2 --out {D}/pairs/ur5_train.npz",
        f"boundary-learn sample pairs --robot ur5 --n-uniform 100000 --n-focused 20000 --seed 1 "
        f"--workers 2 --out {D}/pairs/ur5_test.npz",
        f"boundary-learn train sca-pairwise --data {D}/pairs/ur5_train.npz "
        f"--out {D}/pairs/ur5_pw_uncert.npz --arch 64,64 --steps 12000 --batch 2048 --seed 0 "
        "--tau 0.002",
        f"boundary-learn certify-pairs {D}/pairs/ur5_pw_uncert.npz --data {D}/pairs/ur5_test.npz "
        f"--out {D}/pairs/ur5_pw_cert.npz --n-level 4000 --seed 0",
        "python tools/set_smooth_min_tau.py "
        f"{D}/pairs/ur5_pw_cert.npz {D}/pairs/ur5_pw_tau5.npz 0.005",
        f"boundary-learn certify {D}/pairs/ur5_pw_tau5.npz --n 20000 --n-uniform 40000 "
        "--n-near 10000 --seed 1 --no-search --out models/ur5_sca_pairwise.npz",
    ],
    "panda_sca.npz": [
        f"boundary-learn train sca --data {D}/panda_sca_boundary --out models/panda_sca.npz "
        "--form classification --arch 256,256,128,64 --epochs 36 --batch-size 8192 --lr 4e-3 "
        f"--patience 60 --minutes 52 --seed 0 {TEST} --device cpu",
    ],
    "panda_sca_distance.npz": [
        f"boundary-learn train sca --data {D}/panda_sca_boundary --out models/panda_sca_distance.npz "
        "--form distance --arch 128,128,64,32 --epochs 60 --batch-size 8192 --lr 5e-3 "
        f"--patience 60 --minutes 55 --seed 0 {TEST} --device cpu",
    ],
    "panda_sca_refined.npz": [
        f"boundary-learn refine --model models/panda_sca_distance.npz --data {D}/panda_sca_boundary_500k "
        f"--out {D}/refine/panda_sca_distance_refined.npz --rounds 4 --per-round 30000 --seed 0 "
        "--minutes-per-round 3 --epochs-per-round 4 --replay-rows 500000 --certify-n 10000 "
        f"--overestimate-weight 4 {TEST}",
        f"cp {D}/refine/panda_sca_distance_refined.npz models/panda_sca_refined.npz",
        "boundary-learn certify models/panda_sca_refined.npz --n 100000 --seed 11 --write",
    ],
    "panda_sca_wide.npz": [
        f"boundary-learn train sca --data {D}/panda_sca_boundary --out models/panda_sca_wide.npz "
        "--form classification --arch 128,128,64,32 --epochs 60 --batch-size 8192 --lr 5e-3 "
        f"--patience 60 --minutes 55 --seed 0 {TEST} --device cpu",
    ],
    "panda_sca_paper_arch.npz": [
        f"boundary-learn train sca --data {D}/panda_sca_boundary --out models/panda_sca_paper_arch.npz "
        "--form classification --arch 80,50,30,10 --epochs 300 --batch-size 4096 --lr 3e-3 "
        f"--patience 30 --minutes 40 --seed 0 {TEST} --device cpu",
        "# (killed after 103 epochs to free the CPU for other runs; re-run with --minutes 0.01: resumed for one epoch, then wrote the model file)",
    ],
    "panda_jsdf.npz": [
        f"boundary-learn train jsdf --data {D}/panda_jsdf_train --out models/panda_jsdf.npz "
        "--form structured --arch 64,64,64 --epochs 100 --batch-size 8192 --lr 3e-3 --patience 15 "
        f"--minutes 45 --seed 0 --test {D}/panda_jsdf_test --device cpu",
        "boundary-learn certify models/panda_jsdf.npz --n 100000 --seed 0 --out /tmp/panda_jsdf.npz && "
        "cp /tmp/panda_jsdf.npz models/panda_jsdf.npz  # = --write",
    ],
    "panda_jsdf_compact.npz": [
        f"boundary-learn train jsdf --data {D}/panda_jsdf_train --out {D}/models/panda_jsdf_small.npz "
        "--form structured --arch 32,32,32 --epochs 100 --batch-size 8192 --lr 3e-3 --patience 15 "
        f"--minutes 40 --seed 0 --test {D}/panda_jsdf_test --device cpu",
        f"cp {D}/models/panda_jsdf_small.npz models/panda_jsdf_compact.npz",
        "boundary-learn certify models/panda_jsdf_compact.npz --n 100000 --seed 0 --out /tmp/panda_jsdf_compact.npz && "
        "cp /tmp/panda_jsdf_compact.npz models/panda_jsdf_compact.npz  # = --write",
    ],
    "panda_jsdf_monolithic.npz": [
        f"boundary-learn train jsdf --data {D}/panda_jsdf_train --out models/panda_jsdf_monolithic.npz "
        "--form monolithic --arch 256,256,256,256 --epochs 10 --batch-size 4096 --lr 2e-3 "
        f"--patience 20 --minutes 12 --max-rows 1000000 --seed 0 --test {D}/panda_jsdf_test "
        "--device cpu",
    ],
    "ur5_sca.npz": [
        f"boundary-learn train sca --data {D}/ur5/ur5_sca_boundary --out models/ur5_sca.npz "
        "--form classification --arch 256,256,128,64 --epochs 24 --batch-size 8192 --lr 4e-3 "
        f"--patience 60 --minutes 48 --seed 0 --uniform-test {D}/ur5/ur5_sca_uniform_test "
        f"--near-test {D}/ur5/ur5_sca_boundary_test --device cpu",
        "boundary-learn certify models/ur5_sca.npz --n 20000 --seed 1 --workers 2 --write",
    ],
    "ur5_jsdf.npz": [
        f"boundary-learn train jsdf --data {D}/ur5/ur5_jsdf_train --out models/ur5_jsdf.npz "
        "--form structured --arch 32,32,32 --epochs 100 --minutes 40 --seed 0 "
        f"--test {D}/ur5/ur5_jsdf_test --device cpu",
        "# (resumed once: a first run with --minutes 22 was stopped after base_link; the rerun "
        "continued every link from its checkpoint)",
        "boundary-learn certify models/ur5_jsdf.npz --n 100000 --seed 0 --out /tmp/ur5_jsdf.npz && "
        "cp /tmp/ur5_jsdf.npz models/ur5_jsdf.npz  # = --write",
    ],
}

HEADER = """# Shipped models

Trained on this machine (2 CPU cores) from the datasets in `../datasets/` (regenerate them with
the commands there). Every file is a `boundary_learn` model file (`.npz`, no pickle, checksummed,
robot identity and joint order inside); load it with `boundary_learn.load_model(path, robot=...)`.
Metrics are computed by the exported numpy evaluator against exact-geometry labels on test data
generated with other seeds (never training rows). This page is generated by
`python tools/write_model_cards.py` from the files' own metadata.

NOTES

"""


def main(notes: str = "") -> None:
    parts = [HEADER.replace("NOTES", notes)]
    sca = [MODELS / n for n in COMMANDS if "_sca" in n and (MODELS / n).exists()]
    if sca:
        parts.append("## Certification: the learned level sets against exact geometry\n\n"
                     "`boundary-learn certify MODEL --n 100000 --write` (fresh seeds): points of "
                     "the level set {Γ = L} inside the joint limits, labelled with mesh-BVH "
                     "collision and convex signed distance. ε\\* is the smallest level whose "
                     "level set had no colliding point among N samples; the evaluator's "
                     "default `margin` (and so the controller's ε_SCA) is ε\\* where present. "
                     "Accuracies on fresh uniform / near-boundary (|d| ≤ 2 cm) data.\n\n"
                     + "\n".join(certification_table(sca)) + "\n")
    for name, cmds in COMMANDS.items():
        p = MODELS / name
        if p.exists():
            parts.append(model_card(p, commands=cmds).replace("# `", "## `", 1))
    (MODELS / "README.md").write_text("\n".join(parts))
    print("wrote", MODELS / "README.md")


if __name__ == "__main__":
    import sys

    notes = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("model_notes.md")
    main(notes.read_text())
