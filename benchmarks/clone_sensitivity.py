"""How far may a learned last mile drift from its clone before it stops seating? The peer is the
unperturbed actor on the same held-out trials.

A deployed actor (`RUN/deploy_initial`: the clone before any online step) runs the held-out selection's
trials of a training run (`TrainConfig.seed + SELECT_SEED_OFFSET`, privileged simulated handoffs, as
`insertkit train --select-episodes` evaluates a checkpoint), its mean action shifted per episode by a
constant bias of `sigma` per dimension (actor units; a seeded draw per episode). Online SAC moved the
actor's mean by an RMS of about 0.01 per dimension from its clone (`learner.csv`'s `actor_anchor_mse`
near 1e-4) while its held-out seats fell by a third; this says whether a systematic shift of that size
alone costs seats.

    python benchmarks/clone_sensitivity.py --deploy RUN/deploy_initial --seed 1 --episodes 20 --sigmas 0 0.003 0.01 0.03
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--deploy", required=True, help="a deploy folder of `insertkit train` (residual_sac)")
    ap.add_argument("--seed", type=int, default=1, help="the training run's --seed (its held-out trials)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.003, 0.01, 0.03])
    ap.add_argument(
        "--dims",
        default="xyz,rxryrz",
        help="which action dimensions the bias shifts: any of x y z rx ry rz (TCP frame), comma-free",
    )
    ap.add_argument("--handoff", type=float, default=0.04)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if 0.0 not in args.sigmas:  # the peer: the unshifted actor on the same trials, always in the run
        args.sigmas = [0.0, *args.sigmas]

    import torch

    torch.set_num_threads(1)
    from insertkit.lastmile.learned import LearnedLastMile
    from insertkit.lastmile.training.config import SELECT_SEED_OFFSET, TrainConfig
    from insertkit.lastmile.training.ladder import evaluate_actor
    from insertkit.lastmile.training.rollout import Rollout, ladder_row

    config = TrainConfig(policy="residual_sac", handoff=args.handoff, seed=args.seed)
    rollout = Rollout(config.env_config(), config.inhand_noise)
    actor = LearnedLastMile(args.deploy)
    stream = args.seed + SELECT_SEED_OFFSET
    names = ("rx", "ry", "rz", "x", "y", "z")  # longest first, so "rx" is not read as "x"
    rest, mask = args.dims.replace(",", ""), np.zeros(6)
    for n in names:
        if n in rest:
            mask[("x", "y", "z", "rx", "ry", "rz").index(n)] = 1.0
            rest = rest.replace(n, "")
    if rest:
        raise SystemExit(f"--dims {args.dims!r}: use x y z rx ry rz")
    rows = []
    for sigma in args.sigmas:
        t0 = time.perf_counter()
        results = []
        for i in range(args.episodes):
            bias = mask * np.random.default_rng([args.seed, i, 99]).normal(0.0, sigma, 6)

            def act(x, bias=bias):
                return np.clip(actor.actor_action(x) + bias, -1.0, 1.0)

            results += evaluate_actor(rollout, act, actor.featurizer, [i], stream)
        row = {"sigma": sigma, **ladder_row(results), "seconds": time.perf_counter() - t0}
        rows.append(row)
        base = rows[0]["full"]
        print(
            f"dims {args.dims} sigma {sigma:<6g} full {row['full']:>3}/{row['n']}  partial {row['partial']:>2}  "
            f"mean Tier 3 {row['mean_tier3']:5.1f}  seats vs sigma 0: "
            f"{row['full'] / base if base else float('nan'):.2f}  ({row['seconds']:.0f} s)",
            flush=True,
        )
    rollout.close()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {"deploy": args.deploy, "seed": args.seed, "dims": args.dims, "rows": rows}, f, indent=2
            )


if __name__ == "__main__":
    main()
