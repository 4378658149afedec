"""Speed of the Monte Carlo cost engine (5.34)-(5.35).

N_MC = 1000 sampled ARX(10,10) models x 51 thetas x L = 50 steps, the
prototype's policy (5.38). Peer, measured in the same run: a per-model,
per-theta loop that builds the closed loop as a python-control transfer
function and simulates it with ``control.forced_response`` (timed on a subset
and scaled, reported as such).

    python benchmarks/mc_engine.py [--mc 1000] [--thetas 51] [--peer-models 20]
"""

from __future__ import annotations

import argparse
import time

import control
import numpy as np
from threadpoolctl import threadpool_limits

from mixtune.costs import ReturnSpec
from mixtune.estimate import model_based_cost
from mixtune.plants import make_plant
from mixtune.policies import SeedIntegrator
from mixtune.sysid import ARX


def peer_returns(samples, thetas, spec):
    """Per-model loop: closed loop of plant B/A with controller theta/(1 - theta z^-1), reference 1."""
    num, den = samples.input_polynomials()
    t = np.arange(spec.L)
    out = np.zeros((num.shape[0], thetas.size))
    for i in range(num.shape[0]):
        m = max(num.shape[1], den.shape[1])
        g = control.tf(np.r_[num[i], np.zeros(m - num.shape[1])], np.r_[den[i], np.zeros(m - den.shape[1])], 1)
        for k, th in enumerate(thetas):
            c = control.tf([th, 0], [1, -th], 1)
            loop = control.feedback(g * c, 1)
            _, y = control.forced_response(loop, T=t, U=np.ones(spec.L))
            out[i, k] = spec.returns((np.squeeze(y) - 1.0) ** 2)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mc", type=int, default=1000)
    p.add_argument("--thetas", type=int, default=51)
    p.add_argument("--peer-models", type=int, default=20)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    plant = make_plant("prototype", random_state=0)
    u = rng.standard_normal(200)
    est = ARX(na=10, nb=10, nk=1, kernel="tc").fit(u, plant.identify(u))
    samples = est.sample(args.mc, random_state=1)
    thetas = np.linspace(0, 0.5, args.thetas)
    spec = ReturnSpec(T=10, L=50)
    with threadpool_limits(1):
        model_based_cost(samples, SeedIntegrator(), thetas, spec)  # warm-up
        reps = 5
        t0 = time.perf_counter()
        for _ in range(reps):
            mb = model_based_cost(samples, SeedIntegrator(), thetas, spec)
        t_ours = (time.perf_counter() - t0) / reps
        sub = type(samples)(samples.parameters[: args.peer_models], samples.orders)
        t0 = time.perf_counter()
        ref = peer_returns(sub, thetas, spec)
        t_peer_sub = time.perf_counter() - t0
    t_peer = t_peer_sub * args.mc / args.peer_models
    agree = np.max(np.abs(ref - mb.returns[: args.peer_models]) / np.maximum(np.abs(ref), 1e-12))
    print(f"MC engine: N_MC={args.mc} models x {args.thetas} thetas x L={spec.L} (1 BLAS thread)")
    print(f"  mixtune (vectorised, incl. closed-loop stability):     {t_ours:.3f} s")
    print(f"  per-model control.forced_response loop ({args.peer_models} models timed, scaled to {args.mc}): {t_peer:.1f} s")
    print(f"  ratio peer / mixtune: {t_peer / t_ours:.0f}x   (returns agree to {agree:.1e} relative)")


if __name__ == "__main__":
    main()
