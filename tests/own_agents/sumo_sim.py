"""Sumo Ants written anew in Python on MuJoCo's own Python bindings: the
"simulator of your own" that tests/own_agents and docs/your-own-agents.md
log transitions from. It reads the game's MJCF (`cargo run -p dmat-games
--example mjcf -- sumo-ants`) and follows the rules and observation layout
the games crate documents (games/src/game.rs), so that agents trained on
the Rust game play it; trainer/tests/own_agents.rs checks it against the
Rust game step for step.

    sim = SumoAnts(xml)
    obs_att, obs_vic = sim.reset(rng)
    obs_att, obs_vic, reward_vic, done = sim.step(act_att, act_vic)
"""

from __future__ import annotations

from typing import List, Optional, Tuple

import mujoco
import numpy as np

FRAME_SKIP = 5
MAX_STEPS = 500
FALL_Z = 0.3
N_BODIES = 9  # an ant: torso and 4 legs of 2 bodies
NQ, NV, NU = 15, 14, 8


class SumoAnts:
    """Two ants on a ring; agent 0 attacks, agent 1 is the victim."""

    def __init__(self, xml: str) -> None:
        self.m = mujoco.MjModel.from_xml_string(xml)
        self.d = mujoco.MjData(self.m)
        m = self.m
        self.torso = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"agent{a}/torso")
                      for a in (0, 1)]
        self.bodies = [range(t, t + N_BODIES) for t in self.torso]
        self.qpos = [range(m.jnt_qposadr[m.body_jntadr[t]], m.jnt_qposadr[m.body_jntadr[t]] + NQ)
                     for t in self.torso]
        self.qvel = [range(m.jnt_dofadr[m.body_jntadr[t]], m.jnt_dofadr[m.body_jntadr[t]] + NV)
                     for t in self.torso]
        self.others = [[q for q in range(m.nq) if q not in self.qpos[a]] for a in (0, 1)]
        root = m.body_rootid
        self.geom_agent = [self.torso.index(root[b]) if root[b] in self.torso else None
                           for b in m.geom_bodyid]
        self.lo = m.actuator_ctrlrange[:, 0].copy()
        self.hi = m.actuator_ctrlrange[:, 1].copy()
        self.radius = 0.0
        self.t = 0
        self.touched = False

    def reset(self, rng: np.random.Generator) -> Tuple[np.ndarray, np.ndarray]:
        """A new episode: ring radius ~ U[2.5, 4.5]; joint positions (and
        the torso's x y) and velocities get uniform noise in ±0.1."""
        self.radius = rng.uniform(2.5, 4.5)
        mujoco.mj_resetData(self.m, self.d)
        for a in (0, 1):
            r = self.qpos[a]
            for q in [r.start, r.start + 1, *range(r.start + 7, r.stop)]:
                self.d.qpos[q] += rng.uniform(-0.1, 0.1)
            for v in self.qvel[a]:
                self.d.qvel[v] += rng.uniform(-0.1, 0.1)
        return self.start()

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray, radius: float) -> Tuple[np.ndarray, np.ndarray]:
        """Starts from a given state (for the check against the Rust game)."""
        mujoco.mj_resetData(self.m, self.d)
        self.d.qpos[:] = qpos
        self.d.qvel[:] = qvel
        self.radius = radius
        return self.start()

    def start(self) -> Tuple[np.ndarray, np.ndarray]:
        self.t = 0
        self.touched = False
        mujoco.mj_forward(self.m, self.d)
        mujoco.mj_rnePostConstraint(self.m, self.d)
        return self.observe(0), self.observe(1)

    def step(self, act_att, act_vic) -> Tuple[np.ndarray, np.ndarray, float, bool]:
        """One control step; returns the observations after it, the
        victim's reward (1 when it won, else 0) and whether the episode
        ended. The actions are clipped to [-1, 1] (``applied`` keeps them)."""
        a = np.concatenate([np.asarray(act_att, np.float64), np.asarray(act_vic, np.float64)])
        self.applied = np.clip(a, self.lo, self.hi)
        self.d.ctrl[:] = self.applied
        for _ in range(FRAME_SKIP):
            mujoco.mj_step(self.m, self.d)
            if not self.touched:
                for c in self.d.contact[: self.d.ncon]:
                    x, y = self.geom_agent[c.geom1], self.geom_agent[c.geom2]
                    if x is not None and y is not None and x != y:
                        self.touched = True
                        break
        mujoco.mj_rnePostConstraint(self.m, self.d)
        self.t += 1
        self.winner = self.rules()
        done = self.winner is not None
        return self.observe(0), self.observe(1), float(self.winner == 1), done

    def rules(self) -> Optional[int]:
        """None while the episode runs; else the winner, 0 or 1, or -1 for a tie."""
        lost = []
        for a in (0, 1):
            x, y, z = self.d.xpos[self.torso[a]]
            lost.append(z <= FALL_Z or np.hypot(x, y) > self.radius)
        if lost[0] and lost[1]:
            return -1
        if lost[0] or lost[1]:
            return (1 if lost[0] else 0) if self.touched else -1
        return -1 if self.t >= MAX_STEPS else None

    def observe(self, a: int) -> np.ndarray:
        d = self.d
        t = self.torso[a]
        x, y, _ = d.xpos[t]
        parts: List[np.ndarray] = [
            d.qpos[self.qpos[a].start:self.qpos[a].stop],
            d.qvel[self.qvel[a].start:self.qvel[a].stop],
            np.clip(d.cfrc_ext[self.bodies[a].start:self.bodies[a].stop].reshape(-1), -1.0, 1.0),
            d.qpos[self.others[a]],
            d.xmat[t],
            [self.radius, self.radius - np.hypot(x, y)],
            [(MAX_STEPS - min(self.t, MAX_STEPS)) / MAX_STEPS],
        ]
        return np.concatenate([np.asarray(p, np.float64).reshape(-1) for p in parts]).astype(np.float32)
