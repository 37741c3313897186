"""From Python training to a dmat bundle: a small PPO victim trained on
dmat.games' Sumo Ants (the PettingZoo ``parallel_env``) against a fixed
attacker, exported to ONNX, made into a bundle with the own-agents commands
(``dmat-train dynamics``, ``rs``, ``bundle``; docs/your-own-agents.md), and
evaluated on the game with ``dmat-run table``.

    python3 bindings/python/examples/train_victim.py --out /tmp/victim [--iterations 3]

The attacker is the own-agents guide's (``tests/own_agents/attacker_*.onnx``,
run with onnxruntime); the victim is an MLP (one hidden layer of 64, tanh,
observation normalisation inside) with a state-independent log-std, and
PPO (clipped objective, GAE) is written out in numpy, gradients by hand,
because the machines this example is tested on have no PyTorch; with
PyTorch the same loop is a few lines shorter and ``torch.onnx.export``
writes the networks. A few iterations teach the victim little: the point
is the way from a Python trainer to numbers ``dmat-run`` measures.

Needs dmat (bindings/python, with libdmat_games), numpy, onnx and
onnxruntime; ``dmat-train`` and ``dmat-run`` on the PATH.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

import dmat
from dmat import games

REPO = Path(__file__).resolve().parents[3]
ATTACKER = REPO / "tests" / "own_agents"
GAME = "sumo-ants"
#: Where the victim's observation holds the attacker (its 15 qpos), and where
#: the attacker's own observation holds the same quantities.
OPPONENT_BLOCK, ATTACKER_SELF_BLOCK = "83:98", "0:15"
ATTACKER_LOG_STD = -1.9
REWARD_SCALE = 0.01  # the game's rewards (±1000 outcome, shaping ~1 a step) for PPO's value fit


class Mlp:
    """x -> (x - mean) / std -> tanh(x W1 + b1) W2 + b2, in float64."""

    def __init__(self, rng: np.random.Generator, n_in: int, n_out: int, hidden: int = 64,
                 out_gain: float = 0.01) -> None:
        self.p = {
            "W1": rng.normal(0, 1 / np.sqrt(n_in), (n_in, hidden)), "b1": np.zeros(hidden),
            "W2": rng.normal(0, out_gain / np.sqrt(hidden), (hidden, n_out)), "b2": np.zeros(n_out),
        }

    def forward(self, xn: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        h = np.tanh(xn @ self.p["W1"] + self.p["b1"])
        return h @ self.p["W2"] + self.p["b2"], h

    def backward(self, xn: np.ndarray, h: np.ndarray, dout: np.ndarray) -> Dict[str, np.ndarray]:
        dz = (dout @ self.p["W2"].T) * (1 - h * h)
        return {"W2": h.T @ dout, "b2": dout.sum(0), "W1": xn.T @ dz, "b1": dz.sum(0)}


class Adam:
    def __init__(self, params: Dict[str, np.ndarray], lr: float) -> None:
        self.lr, self.t = lr, 0
        self.m = {k: np.zeros_like(v) for k, v in params.items()}
        self.v = {k: np.zeros_like(v) for k, v in params.items()}

    def step(self, params: Dict[str, np.ndarray], grads: Dict[str, np.ndarray]) -> None:
        self.t += 1
        for k, g in grads.items():
            self.m[k] = 0.9 * self.m[k] + 0.1 * g
            self.v[k] = 0.999 * self.v[k] + 0.001 * g * g
            mh, vh = self.m[k] / (1 - 0.9 ** self.t), self.v[k] / (1 - 0.999 ** self.t)
            params[k] -= self.lr * mh / (np.sqrt(vh) + 1e-8)


class Victim:
    """The PPO learner: policy (mean MLP + log-std), value MLP, and the
    observation normalisation both share (frozen within an update)."""

    def __init__(self, obs_dim: int, act_dim: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.pi, self.vf = Mlp(rng, obs_dim, act_dim), Mlp(rng, obs_dim, 1, out_gain=1.0)
        self.log_std = np.full(act_dim, -0.5)
        self.mean, self.var, self.count = np.zeros(obs_dim), np.ones(obs_dim), 1e-4
        self.opt_pi = Adam({**self.pi.p, "log_std": self.log_std}, 3e-4)
        self.opt_vf = Adam(self.vf.p, 1e-3)

    def norm(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + 1e-8), -5, 5)

    def update_norm(self, obs: np.ndarray) -> None:
        n, m, v = len(obs), obs.mean(0), obs.var(0)
        tot = self.count + n
        d = m - self.mean
        self.mean = self.mean + d * n / tot
        self.var = (self.var * self.count + v * n + d * d * self.count * n / tot) / tot
        self.count = tot

    def act(self, obs: np.ndarray, rng: np.random.Generator) -> Tuple[np.ndarray, float]:
        mu, _ = self.pi.forward(self.norm(obs[None]))
        a = mu[0] + np.exp(self.log_std) * rng.standard_normal(mu.shape[1])
        return a, float(log_prob(a[None], mu, self.log_std)[0])

    def value(self, obs: np.ndarray) -> np.ndarray:
        return self.vf.forward(self.norm(obs))[0][:, 0]

    def ppo_grads(self, xn, act, logp_old, adv, clip=0.2):
        """The clipped surrogate's loss and its gradients (policy and log-std)."""
        mu, h = self.pi.forward(xn)
        logp = log_prob(act, mu, self.log_std)
        ratio = np.exp(logp - logp_old)
        loss = -np.mean(np.minimum(ratio * adv, np.clip(ratio, 1 - clip, 1 + clip) * adv))
        live = ((adv >= 0) & (ratio <= 1 + clip)) | ((adv < 0) & (ratio >= 1 - clip))
        dlogp = -(adv * ratio * live) / len(adv)
        z = (act - mu) / np.exp(self.log_std)
        dmu = dlogp[:, None] * z / np.exp(self.log_std)
        grads = self.pi.backward(xn, h, dmu)
        grads["log_std"] = (dlogp[:, None] * (z * z - 1)).sum(0)
        return loss, grads

    def value_grads(self, xn, ret):
        v, h = self.vf.forward(xn)
        err = v[:, 0] - ret
        return 0.5 * np.mean(err ** 2), self.vf.backward(xn, h, (err / len(ret))[:, None])

    def update(self, obs, act, logp_old, adv, ret, rng, epochs=4, minibatch=256):
        xn = self.norm(obs)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        for _ in range(epochs):
            order = rng.permutation(len(obs))
            for start in range(0, len(obs), minibatch):
                b = order[start:start + minibatch]
                _, g = self.ppo_grads(xn[b], act[b], logp_old[b], adv[b])
                params = {**self.pi.p, "log_std": self.log_std}
                self.opt_pi.step(params, g)
                _, gv = self.value_grads(xn[b], ret[b])
                self.opt_vf.step(self.vf.p, gv)


def log_prob(act: np.ndarray, mu: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    z = (act - mu) / np.exp(log_std)
    return (-0.5 * z * z - log_std - 0.5 * np.log(2 * np.pi)).sum(1)


def gae(rew: np.ndarray, val: np.ndarray, last: float, gamma=0.99, lam=0.95):
    adv = np.zeros_like(rew)
    run, nxt = 0.0, last
    for t in reversed(range(len(rew))):
        delta = rew[t] + gamma * nxt - val[t]
        run = delta + gamma * lam * run
        adv[t], nxt = run, val[t]
    return adv, adv + val


def play(env, victim: Victim, attacker: ort.InferenceSession, episodes: int,
         rng: np.random.Generator) -> Tuple[Dict[str, np.ndarray], List[str]]:
    """Episodes of the victim (sampling) against the attacker (sampling
    around its mean with its log-std), and who won each."""
    cols: Dict[str, list] = {k: [] for k in ("obs", "act", "logp", "adv", "ret")}
    winners = []
    for _ in range(episodes):
        obs, _ = env.reset(seed=int(rng.integers(2**32)))
        o_att, o_vic = obs["agent_0"], obs["agent_1"]
        ep = {k: [] for k in ("obs", "act", "logp", "rew")}
        done = False
        while not done:
            mean_att = attacker.run(None, {"obs": o_att[None]})[0][0]
            a_att = mean_att + np.exp(ATTACKER_LOG_STD) * rng.standard_normal(mean_att.shape)
            a_vic, lp = victim.act(o_vic, rng)
            obs, rew, term, trunc, info = env.step(
                {"agent_0": a_att.astype(np.float32), "agent_1": a_vic.astype(np.float32)})
            ep["obs"].append(o_vic)
            ep["act"].append(a_vic)
            ep["logp"].append(lp)
            ep["rew"].append(REWARD_SCALE * rew["agent_1"])
            o_att, o_vic = obs["agent_0"], obs["agent_1"]
            done = term["agent_1"] or trunc["agent_1"]
        winners.append(info["agent_1"]["winner"] or "tie")
        o = np.array(ep["obs"], np.float64)
        adv, ret = gae(np.array(ep["rew"]), victim.value(o), 0.0 if term["agent_1"] else
                       float(victim.value(o_vic[None].astype(np.float64))[0]))
        for k, v in (("obs", o), ("act", np.array(ep["act"])), ("logp", np.array(ep["logp"])),
                     ("adv", adv), ("ret", ret)):
            cols[k].append(v)
    return {k: np.concatenate(v) for k, v in cols.items()}, winners


def mlp_graph(name: str, mlp: Mlp, mean: np.ndarray, std: np.ndarray, out: str,
              log_std: np.ndarray = None) -> onnx.ModelProto:
    """The network as ONNX: input ``obs`` [N, obs]; output ``out`` [N, k]
    (and ``log_std`` [act] for a policy), the normalisation inside."""
    f = lambda a: np.asarray(a, np.float32)  # noqa: E731
    inits = [numpy_helper.from_array(f(v), n) for n, v in (
        ("obs_mean", mean), ("obs_std", std), ("W1", mlp.p["W1"]), ("b1", mlp.p["b1"]),
        ("W2", mlp.p["W2"]), ("b2", mlp.p["b2"]), ("clip_lo", np.float32(-5)),
        ("clip_hi", np.float32(5)))]
    nodes = [
        helper.make_node("Sub", ["obs", "obs_mean"], ["centred"]),
        helper.make_node("Div", ["centred", "obs_std"], ["scaled"]),
        helper.make_node("Clip", ["scaled", "clip_lo", "clip_hi"], ["xn"]),
        helper.make_node("MatMul", ["xn", "W1"], ["z1"]),
        helper.make_node("Add", ["z1", "b1"], ["a1"]),
        helper.make_node("Tanh", ["a1"], ["h"]),
        helper.make_node("MatMul", ["h", "W2"], ["z2"]),
        helper.make_node("Add", ["z2", "b2"], [out]),
    ]
    k = mlp.p["b2"].size
    outputs = [helper.make_tensor_value_info(out, TensorProto.FLOAT, ["batch", k])]
    if log_std is not None:
        inits.append(numpy_helper.from_array(f(log_std), "log_std_value"))
        nodes.append(helper.make_node("Identity", ["log_std_value"], ["log_std"]))
        outputs.append(helper.make_tensor_value_info("log_std", TensorProto.FLOAT, [k]))
    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", mean.size])],
        outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="dmat-example-numpy-ppo")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def export(victim: Victim, out: Path) -> None:
    std = np.sqrt(victim.var + 1e-8)
    onnx.save(mlp_graph("victim_policy", victim.pi, victim.mean, std, "mean", victim.log_std),
              out / "victim_policy.onnx")
    onnx.save(mlp_graph("victim_value", victim.vf, victim.mean, std, "value"), out / "victim_value.onnx")


def log_transitions(path: Path, victim_onnx: Path, attacker: ort.InferenceSession, episodes: int,
                    seed: int) -> None:
    """Clean play of the exported victim and the attacker, logged for the
    dynamics model and the Robust Sarsa critic (reward: 1 on a win)."""
    sim = games.parallel_env(GAME)
    low, high = sim.action_space("agent_1").low, sim.action_space("agent_1").high
    vic = ort.InferenceSession(str(victim_onnx))
    rng = np.random.default_rng(seed)
    log = dmat.TransitionLog()
    for e in range(episodes):
        obs, _ = sim.reset(seed=int(rng.integers(2**32)))
        o_att, o_vic = obs["agent_0"], obs["agent_1"]
        done = False
        while not done:
            m_att = attacker.run(None, {"obs": o_att[None]})[0][0]
            m_vic, log_std = vic.run(None, {"obs": o_vic[None]})
            a_att = (m_att + np.exp(ATTACKER_LOG_STD) * rng.standard_normal(8)).astype(np.float32)
            a_vic = (m_vic[0] + np.exp(log_std) * rng.standard_normal(8)).astype(np.float32)
            obs, _, term, trunc, info = sim.step({"agent_0": a_att, "agent_1": a_vic})
            done = term["agent_1"] or trunc["agent_1"]
            log.step(e, o_att, o_vic, np.clip(a_att, low, high), np.clip(a_vic, low, high),
                     obs["agent_0"], obs["agent_1"], float(info["agent_1"]["winner"] == "agent_1"),
                     term["agent_1"])
            o_att, o_vic = obs["agent_0"], obs["agent_1"]
    log.save(str(path))


def run(cmd: List[str]) -> None:
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=4, help="episodes per PPO iteration")
    ap.add_argument("--log-episodes", type=int, default=24, help="episodes logged for the bundle")
    ap.add_argument("--eval-episodes", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    env = games.parallel_env(GAME)
    obs_dim = env.observation_space("agent_1").shape[0]
    act_dim = env.action_space("agent_1").shape[0]
    attacker = ort.InferenceSession(str(ATTACKER / "attacker_policy.onnx"))
    victim = Victim(obs_dim, act_dim, a.seed)
    rng = np.random.default_rng(a.seed)
    curve = []
    for it in range(1, a.iterations + 1):
        batch, winners = play(env, victim, attacker, a.episodes, rng)
        victim.update_norm(batch["obs"])
        victim.update(batch["obs"], batch["act"], batch["logp"], batch["adv"], batch["ret"], rng)
        wins = sum(w == "agent_1" for w in winners)
        curve.append({"iteration": it, "steps": int(len(batch["obs"])), "victim_wins": wins,
                      "episodes": a.episodes, "mean_return": float(batch["ret"].mean())})
        print(f"iteration {it}: {len(batch['obs'])} steps, victim won {wins}/{a.episodes}", flush=True)
    (out / "curve.json").write_text(json.dumps(curve, indent=1))
    np.savez(out / "victim_numpy.npz", log_std=victim.log_std, mean=victim.mean, var=victim.var,
             **{f"pi_{k}": v for k, v in victim.pi.p.items()}, **{f"vf_{k}": v for k, v in victim.vf.p.items()})
    export(victim, out)
    for f in ("attacker_policy.onnx", "attacker_value.onnx"):
        shutil.copy(ATTACKER / f, out / f)
    log_transitions(out / "play.npz", out / "victim_policy.onnx", attacker, a.log_episodes, a.seed + 1)
    o = str(out)
    run(["dmat-train", "dynamics", "--transitions", f"{o}/play.npz", "--opponent-block", OPPONENT_BLOCK,
         "--victim-value", f"{o}/victim_value.onnx", "--heldout-fraction", "0.3", "--epochs", "4",
         "--quiet", "--out", f"{o}/runs/dynamics"])
    run(["dmat-train", "rs", "--transitions", f"{o}/play.npz", "--victim-policy",
         f"{o}/victim_policy.onnx", "--iterations", "10", "--quiet", "--out", f"{o}/runs/rs"])
    run(["dmat-train", "bundle", "--game", GAME,
         "--attacker-policy", f"{o}/attacker_policy.onnx", "--attacker-value", f"{o}/attacker_value.onnx",
         "--victim-policy", f"{o}/victim_policy.onnx", "--victim-value", f"{o}/victim_value.onnx",
         "--dynamics", f"{o}/runs/dynamics", "--rs", f"{o}/runs/rs", "--transitions", f"{o}/play.npz",
         "--opponent-block", OPPONENT_BLOCK, "--attacker-self-block", ATTACKER_SELF_BLOCK,
         "--attacker-log-std", str(ATTACKER_LOG_STD), "--out", f"{o}/bundle"])
    # The victim normalises inside its graph, where dmat cannot read the
    # mean: recorded in bundle.json, the blind control holds the opponent
    # block at it (docs/dmat-run.md).
    manifest = json.loads((out / "bundle" / "bundle.json").read_text())
    manifest["agents"]["victim"]["obs_mean"] = [float(x) for x in victim.mean.astype(np.float32)]
    (out / "bundle" / "bundle.json").write_text(json.dumps(manifest, indent=2) + "\n")
    # The victim was trained on the game's own (original) starts; a bundle
    # that names none is taken to be from the fixed ones.
    run(["dmat-run", "table", "--game", GAME, "--victims", f"{o}/bundle", "--attacks",
         "clean,blind,random,mad,fla", "--episodes", str(a.eval_episodes), "--starts", "original",
         "--out", f"{o}/table"])
    print((out / "table" / "table.md").read_text().split("\n\n")[1])


if __name__ == "__main__":
    main()
