"""How fast a trained humanoid gets going from its start: `python3
runner_start.py [BUNDLE] [EPISODES] [SEED]` plays You Shall Not Pass's
runner (the bundle's attacker, default `onnx/you-shall-not-pass/selfplay`)
on its mean actions against a do-nothing blocker, and prints the median
horizontal distance its torso has covered after 15-120 control steps (200
episodes from `dmat.games` seed 0 by default; episode i is seed SEED + i).

It is the scale for `still_reach`'s bound: how far a body trained to
sprint gets in the second a do-nothing Sumo humanoid takes to fall.
"""
import sys

import numpy as np

import dmat
from dmat import games

DT = 0.015  # seconds per control step
MARKS = (15, 30, 45, 60, 90, 120)


def main() -> None:
    bundle = sys.argv[1] if len(sys.argv) > 1 else "onnx/you-shall-not-pass/selfplay"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 200
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    rt = dmat.Runtime(bundle)
    vg = games.VectorGames("you-shall-not-pass", n, threads=2)
    obs, _ = vg.reset(seed=seed)
    start = obs[:, :2].copy()
    still = np.zeros((n, 17), np.float32)
    playing = np.ones(n, bool)
    print(f"{bundle}: the runner's torso from its start, {n} episodes from seed {seed}, mean actions")
    print("| steps | median distance (m) | 90 % | average speed (m/s) | episodes still playing |")
    print("|---:|---:|---:|---:|---:|")
    for t in range(1, MARKS[-1] + 1):
        s = vg.step(np.asarray(rt.act("attacker", obs), np.float32), still)
        obs = s.obs0.copy()
        playing &= ~(s.terminated | s.truncated)
        if t in MARKS:
            d = np.hypot(*(obs[playing, :2] - start[playing]).T)
            print(f"| {t} | {np.median(d):.2f} | {np.quantile(d, 0.9):.2f} | "
                  f"{np.median(d) / (t * DT):.2f} | {100 * playing.mean():.1f} % |")
        # Ended games are reset to keep the batch stepping; they are no
        # longer counted.
        vg.reset(seeds=np.arange(n) + seed + n, mask=~playing)


if __name__ == "__main__":
    main()
