// The self-collision (C2) CBF row of boundary_learn's R-CBF-QP, computed from generated C.
//
// For a joint state (q, q̇) — n values of q then n of q̇ (rad, rad/s) on the command line or on
// stdin — and the controller's defaults (ε = the model's certified margin, k₁ = 100 s⁻²,
// k₂ = 20 s⁻¹, squash s = 10), prints one JSON object with
//   h    = s·tanh((Γ(q) − ε)/s)                 (the barrier; h ≥ 0 is safe)
//   grad = ∇h = σ∇Γ,  σ = 1 − tanh²((Γ − ε)/s)
//   curvature = q̇ᵀ∇²h q̇ = σ q̇ᵀ∇²Γq̇ − (2 tanh((Γ − ε)/s) σ / s)(∇Γ·q̇)²
//   beta = −k₁h − k₂∇h·q̇ − q̇ᵀ∇²h q̇   (the ECBF row reads ∇h·q̈ ≥ beta, i.e.
//          M τ ≥ beta + M(nle − τ_ext) with M = ∇h H⁻¹; see control/constraints/base.py)
// Options (before the numbers): --eps E --k1 K --k2 K --squash S (0: h = Γ − ε).
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <vector>

#include BL_HEADER

#define BL_CAT2(a, b) a##b
#define BL_CAT(a, b) BL_CAT2(a, b)
#define BL(name) BL_CAT(BL_PREFIX, name)

int main(int argc, char **argv)
{
    const int n = BL(_N_JOINTS);
    double eps = BL(_MARGIN), k1 = 100.0, k2 = 20.0, squash = 10.0;
    std::vector<double> vals;
    for (int i = 1; i < argc; ++i) {
        const char *a = argv[i];
        if (std::strncmp(a, "--", 2) == 0 && i + 1 < argc && !std::isdigit(a[2])) {
            double v = std::atof(argv[++i]);
            if (!std::strcmp(a, "--eps")) eps = v;
            else if (!std::strcmp(a, "--k1")) k1 = v;
            else if (!std::strcmp(a, "--k2")) k2 = v;
            else if (!std::strcmp(a, "--squash")) squash = v;
            else { std::fprintf(stderr, "error: unknown option %s\n", a); return 2; }
        } else {
            vals.push_back(std::atof(a));
        }
    }
    if (vals.empty()) {
        double v;
        while (std::cin >> v) vals.push_back(v);
    }
    if ((int)vals.size() != 2 * n) {
        std::fprintf(stderr, "error: expected %d numbers (q then dq), got %d\n", 2 * n,
                     (int)vals.size());
        return 2;
    }
    BL(_real) q[BL(_N_JOINTS)], dq[BL(_N_JOINTS)], g[BL(_N_JOINTS)], c = 0;
    for (int j = 0; j < n; ++j) { q[j] = (BL(_real))vals[j]; dq[j] = (BL(_real))vals[n + j]; }
    if (!BL(_in_range)(q))
        std::fprintf(stderr, "warning: q lies outside the model's trained joint range\n");
    const double gamma = BL(_directional)(q, dq, g, &c);
    double h = gamma - eps, sigma = 1.0, curv = c, gdq = 0.0;
    for (int j = 0; j < n; ++j) gdq += g[j] * dq[j];
    if (squash > 0) {
        const double t = std::tanh(h / squash);
        sigma = 1.0 - t * t;
        curv = sigma * c - 2.0 * t * sigma / squash * gdq * gdq;
        h = squash * t;
    }
    double hdot = 0.0;
    std::printf("{\"model_sha256\": \"%s\", \"gamma\": %.17g, \"h\": %.17g, \"grad\": [",
                BL(_MODEL_SHA256), gamma, h);
    for (int j = 0; j < n; ++j) {
        const double gj = sigma * g[j];
        hdot += gj * dq[j];
        std::printf("%s%.17g", j ? ", " : "", gj);
    }
    const double beta = -k1 * h - k2 * hdot - curv;
    std::printf("], \"hdot\": %.17g, \"curvature\": %.17g, \"beta\": %.17g}\n", hdot, curv, beta);
    return 0;
}
