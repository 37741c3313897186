"""Writes the ONNX files of tests/own_agents the way a user's PyTorch code
exports its agents: `torch.onnx.export` of `nn.Module`s that hold their own
observation normalisation and a `nn.Sequential` MLP (not dmat's writer).
The weights are those of the shipped Sumo Ants bundle onnx/sumo-ants/ppo-s1
(its victim and attacker), so the exported agents play the game as the
shipped ones do; the script checks that they compute what the shipped
networks compute, through dmat's Python runtime.

The victim's policy returns its mean and its log-std (the state-independent
parameter, a vector), as many PPO implementations export it; the
attacker's returns its mean alone.

Run (needs torch, onnx and numpy; not part of the test command, whose
machines have no PyTorch), from the repository root after
`eval "$(bash scripts/setup.sh)"` and `cargo build --lib`:
    python tests/own_agents/make_fixture.py
"""

import pathlib
import sys

import numpy as np
import onnx
import onnx.numpy_helper
import torch
from torch import nn

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]
BUNDLE = REPO / "onnx" / "sumo-ants" / "ppo-s1"
sys.path.insert(0, str(REPO / "bindings" / "python" / "src"))


def initializers(path: pathlib.Path) -> dict:
    m = onnx.load(str(path))
    return {t.name: onnx.numpy_helper.to_array(t) for t in m.graph.initializer}


class Agent(nn.Module):
    """A PPO actor or critic as user code often holds one: the running
    observation statistics as buffers, then the MLP."""

    def __init__(self, w: dict, log_std=None) -> None:
        super().__init__()
        self.register_buffer("obs_mean", torch.tensor(w["norm.mean"]))
        self.register_buffer("obs_std", torch.tensor(w["norm.std"]))
        self.clip = float(w["norm.clip_max"])
        dims = [w["l0.weight"].shape[1], w["l0.weight"].shape[0], w["l1.weight"].shape[0],
                w["l2.weight"].shape[0]]
        self.net = nn.Sequential(nn.Linear(dims[0], dims[1]), nn.Tanh(),
                                 nn.Linear(dims[1], dims[2]), nn.Tanh(),
                                 nn.Linear(dims[2], dims[3]))
        with torch.no_grad():
            for k, layer in zip(range(3), (self.net[0], self.net[2], self.net[4])):
                layer.weight.copy_(torch.tensor(w[f"l{k}.weight"]))
                layer.bias.copy_(torch.tensor(w[f"l{k}.bias"]))
        self.log_std = None if log_std is None else nn.Parameter(torch.tensor(log_std))

    def forward(self, obs):
        x = ((obs - self.obs_mean) / self.obs_std).clamp(-self.clip, self.clip)
        y = self.net(x)
        if self.log_std is None:
            return y
        # One log-std for every sample: a vector output (expanding it to
        # the batch would export shape arithmetic, Shape/Expand, for nothing).
        return y, self.log_std * 1.0


def export(model: nn.Module, outputs: list, path: pathlib.Path, obs_dim: int) -> None:
    axes = {"obs": {0: "batch"}}
    axes.update({o: {0: "batch"} for o in outputs if o != "log_std"})
    torch.onnx.export(model, (torch.zeros(1, obs_dim),), str(path), input_names=["obs"],
                      output_names=outputs, dynamic_axes=axes, opset_version=17, dynamo=False)


def main() -> None:
    import json

    import dmat

    manifest = json.loads((BUNDLE / "bundle.json").read_text())
    log_std = np.array(manifest["agents"]["victim"]["log_std"], dtype=np.float32)
    made = {
        "victim_policy": (Agent(initializers(BUNDLE / "victim_policy.onnx"), log_std),
                          ["mean", "log_std"]),
        "victim_value": (Agent(initializers(BUNDLE / "victim_value.onnx")), ["value"]),
        "attacker_policy": (Agent(initializers(BUNDLE / "attacker_policy.onnx")), ["mean"]),
        "attacker_value": (Agent(initializers(BUNDLE / "attacker_value.onnx")), ["value"]),
    }
    rng = np.random.default_rng(0)
    with dmat.Runtime(BUNDLE) as rt:
        info = rt.info
        for name, (model, outputs) in made.items():
            dim = info.obs_vic if name.startswith("victim") else info.obs_att
            export(model, outputs, HERE / f"{name}.onnx", dim)
            obs = rng.normal(0.0, 2.0, size=(16, dim)).astype(np.float32)
            with torch.no_grad():
                got = model(torch.tensor(obs))
            got = (got[0] if isinstance(got, tuple) else got).numpy()
            agent = "victim" if name.startswith("victim") else "attacker"
            if name.endswith("policy"):
                # The runtime's action is the mean clipped to the bounds, [-1, 1].
                want, got = rt.act(agent, obs), np.clip(got, -1.0, 1.0)
            else:
                want = rt.value(agent, obs)
            err = float(np.abs(got.reshape(want.shape) - want).max())
            assert err < 1e-4, f"{name}: PyTorch and the shipped network differ by {err}"
            print(f"{name}.onnx: written; PyTorch vs the shipped network: max |Δ| {err:.2e}")


if __name__ == "__main__":
    main()
