"""Writes the torch.onnx.export fixture of trainer/tests/torch_export.rs.

A Sumo Ants victim policy and value function as plain `nn.Sequential` MLPs
(the way other RL libraries build and export them), exported with
`torch.onnx.export`, and the oracle: torch.autograd's gradients of the
MAD and VDiff objectives with respect to a perturbation δ of the opponent
block, on fixed inputs. The Rust test loads the two files into a bundle and
checks the runtime's gradients against these numbers (and against libtorch
autograd through tch, live).

Run (needs torch==2.13.0, onnx, onnxscript; not part of the test command):
    python make_fixture.py
"""

import json
import pathlib

import torch
from torch import nn

OBS, ACT = 110, 8  # dmat-games sumo-ants: victim observation and action sizes
# The victim's opponent block (the attacker's qpos in the victim's observation).
BLOCK = list(range(83, 98))
HERE = pathlib.Path(__file__).parent


def mlp(out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(OBS, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, out_dim)
    )


def main() -> None:
    torch.manual_seed(0)
    policy, value = mlp(ACT), mlp(1)
    for net in (policy, value):
        for p in net.parameters():
            p.data += 0.3 * torch.randn_like(p)
    log_std = -0.5 + 0.2 * torch.randn(ACT)
    x = torch.zeros(2, OBS)
    batch = torch.export.Dim("batch")
    for net, name, out in ((policy, "policy", "mean"), (value, "value", "value")):
        torch.onnx.export(
            net,
            (x,),
            str(HERE / f"{name}.onnx"),
            input_names=["obs"],
            output_names=[out],
            dynamic_shapes=({0: batch},),
            dynamo=True,
            external_data=False,
        )
    n = 4
    obs = 2.0 * torch.randn(n, OBS)
    delta = 0.5 * torch.randn(n, len(BLOCK))
    place = torch.zeros(len(BLOCK), OBS)
    place[torch.arange(len(BLOCK)), torch.tensor(BLOCK)] = 1.0

    def perturbed(d: torch.Tensor) -> torch.Tensor:
        return obs + d @ place

    d = delta.clone().requires_grad_(True)
    diff = policy(obs).detach() - policy(perturbed(d))
    mad = (diff.pow(2) * 0.5 * torch.exp(-2.0 * log_std)).sum(1)
    (mad_grad,) = torch.autograd.grad(mad.sum(), d)
    d = delta.clone().requires_grad_(True)
    vdiff = -value(perturbed(d)).squeeze(1)
    (vdiff_grad,) = torch.autograd.grad(vdiff.sum(), d)
    fixture = {
        "torch": torch.__version__,
        "obs_dim": OBS,
        "act_dim": ACT,
        "block": BLOCK,
        "log_std": log_std.tolist(),
        "obs": obs.tolist(),
        "delta": delta.tolist(),
        "mean": policy(obs).tolist(),
        "value": value(obs).squeeze(1).tolist(),
        "mad": mad.tolist(),
        "mad_grad": mad_grad.tolist(),
        "vdiff": vdiff.tolist(),
        "vdiff_grad": vdiff_grad.tolist(),
    }
    (HERE / "autograd.json").write_text(json.dumps(fixture, indent=1) + "\n")


if __name__ == "__main__":
    main()
