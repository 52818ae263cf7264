"""Export a trained checkpoint to ONNX with its contract, so deployment needs nothing else.

    export_onnx("runs/mlp", "runs/mlp/policy.onnx")

The graph is the whole policy (train.policies: features, normalization, network, clamp):
inputs "state" [B, H, 8] and "setpoint" [B, H, 8] float32 in raw SI units (deploy.contract),
and for image policies "image", "past_action" and "attitude" as their contract has them;
output "action" [B, 4] normalized sticks; the batch axis is dynamic. The contract
(deploy.contract.PolicyContract: policy type, rate = the dataset's fps, history, feature names
and order, channel map, source dataset, stats) is JSON in metadata_props[CONTRACT_KEY].
`onnx.checker.check_model` must pass before the file is written.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from deploy.contract import CONTRACT_KEY, ContractError, PolicyContract
from deploy.trim import DEFAULT_TRIM
from train.trainer import load_checkpoint

OPSET = 17


class _Graph(torch.nn.Module):
    """The exported signature: the contract's inputs in its order (state, setpoint, and for image
    policies image, past_action, attitude as the contract has them) -> action, nothing else."""

    def __init__(self, policy, names: list[str]):
        super().__init__()
        self.policy = policy
        self.names = list(names)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.policy(**dict(zip(self.names, inputs)))


def _declare_unread_inputs(model, names: list[str], shapes: dict) -> None:
    """The exporter drops graph inputs the network never reads (the cnn policy's setpoint);
    the contract's signature keeps them: declare them again, in the contract's order."""
    import onnx

    have = {i.name for i in model.graph.input}
    inputs = list(model.graph.input)
    for pos, name in enumerate(names):
        if name not in have:
            vi = onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, shapes[name])
            inputs.insert(pos, vi)
    del model.graph.input[:]
    model.graph.input.extend(inputs)


def contract_from_meta(meta: dict) -> PolicyContract:
    """The PolicyContract of a checkpoint's config.json."""
    from deploy.contract import ImageSpec

    c = meta["contract"]
    stats = {k: {"mean": v["mean"], "std": v["std"]} for k, v in meta["stats"].items()}
    image = ImageSpec(**c["image"]) if c.get("image") else None
    return PolicyContract(policy_type=c["policy_type"], rate_hz=float(c["rate_hz"]), history=int(c["history"]),
                          state_names=tuple(c["state_names"]), setpoint_names=tuple(c["setpoint_names"]),
                          action_names=tuple(c["action_names"]), channel_map=c["channel_map"], image=image,
                          source_dataset=str(c.get("source_dataset", "")), stats=stats,
                          command_history=int(c.get("command_history", 0)),
                          command_period_s=float(c.get("command_period_s", 0.5)),
                          attitude_names=tuple(c.get("attitude_names", ())))  # fmt: skip


def export_onnx(checkpoint: str | Path, out_path: str | Path, opset: int = OPSET,
                trim: dict | None = DEFAULT_TRIM) -> Path:
    """Write the checkpoint's policy as ONNX at out_path (parent folders created). trim: the
    integral trim gains the drone wraps the policy in (deploy.trim; the evaluation's default),
    written into the contract; None: the bare policy flies."""
    import dataclasses

    policy, meta = load_checkpoint(checkpoint)
    contract = contract_from_meta(meta)
    if trim is not None and contract.image is None:  # the trim integrates the setpoint error: not for a cnn
        contract = dataclasses.replace(contract, trim={k: list(v) if isinstance(v, tuple) else v for k, v in trim.items()})
    return write_onnx(policy, contract, out_path, opset)


def write_onnx(policy: torch.nn.Module, contract: PolicyContract, out_path: str | Path, opset: int = OPSET) -> Path:
    """A policy module (eval mode) as ONNX with its contract: the contract's signature (state,
    setpoint, and image when contract.image is set), checked by onnx.checker before it is written."""
    import onnx

    policy.eval()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    H = contract.history
    example = (torch.zeros(2, H, len(contract.state_names)), torch.zeros(2, H, len(contract.setpoint_names)))
    names = ["state", "setpoint"]
    shapes = {"state": ["batch", H, len(contract.state_names)], "setpoint": ["batch", H, len(contract.setpoint_names)]}
    if contract.image is not None:
        im = contract.image
        example = (*example, torch.zeros(2, 3, im.height, im.width))
        names = [*names, "image"]
        shapes["image"] = ["batch", 3, im.height, im.width]
    if contract.command_history:
        if contract.image is None:
            raise ContractError("a contract with command_history needs an image policy (only the cnn reads past commands)")
        k = contract.command_history
        example = (*example, torch.zeros(2, k, len(contract.action_names)))
        names = [*names, "past_action"]
        shapes["past_action"] = ["batch", k, len(contract.action_names)]
    if contract.attitude_names:
        if contract.image is None:
            raise ContractError("a contract with attitude_names needs an image policy (only the cnn reads the attitude)")
        example = (*example, torch.zeros(2, H, len(contract.attitude_names)))
        names = [*names, "attitude"]
        shapes["attitude"] = ["batch", H, len(contract.attitude_names)]
    graph = _Graph(policy, names)
    tmp = out.with_name(out.name + ".tmp")
    with torch.no_grad(), warnings.catch_warnings():
        # the TorchScript exporter (dynamo=False) is deprecated but exports this graph as is;
        # its tracer warns about the shape check, which is constant for a fixed history
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(graph, example, str(tmp), input_names=names, output_names=["action"],
                          dynamic_axes={**{n: {0: "batch"} for n in names}, "action": {0: "batch"}},
                          opset_version=opset, dynamo=False)  # fmt: skip
    model = onnx.load(str(tmp))
    tmp.unlink()
    _declare_unread_inputs(model, names, shapes)
    del model.metadata_props[:]
    entry = model.metadata_props.add()
    entry.key, entry.value = CONTRACT_KEY, contract.to_json()
    model.producer_name = "cyberpilot"
    model.doc_string = f"cyberpilot {contract.policy_type} policy trained on {contract.source_dataset}"
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(out))
    return out


def read_contract(model_path: str | Path) -> PolicyContract:
    """The contract embedded in an ONNX file (ContractError if there is none)."""
    import onnx

    model = onnx.load(str(model_path), load_external_data=False)
    for p in model.metadata_props:
        if p.key == CONTRACT_KEY:
            return PolicyContract.from_json(p.value)
    raise ContractError(f"{model_path}: the ONNX model has no {CONTRACT_KEY!r} metadata (export it with `cyberpilot export`)")


def onnx_session(model_path: str | Path, threads: int = 1):
    """An onnxruntime InferenceSession on CPU with `threads` intra-op threads."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(model_path), opts, providers=["CPUExecutionProvider"])


def compare_with_torch(checkpoint: str | Path, model_path: str | Path, state: np.ndarray,
                       setpoint: np.ndarray, image: np.ndarray | None = None,
                       past_action: np.ndarray | None = None, attitude: np.ndarray | None = None) -> float:
    """Largest |torch - onnxruntime| over a batch of windows (state, setpoint [B, H, 8]; image
    [B, 3, h, w] RGB 0..1 for image policies; past_action [B, K, 4] for those fed their own
    past commands; attitude [B, H, 4] for those reading it)."""
    policy, _ = load_checkpoint(checkpoint)
    feeds = {"state": state, "setpoint": setpoint}
    for name, value in (("image", image), ("past_action", past_action), ("attitude", attitude)):
        if value is not None:
            feeds[name] = value
    with torch.no_grad():
        ref = policy(**{k: torch.from_numpy(v) for k, v in feeds.items()}).numpy()
    got = onnx_session(model_path).run(["action"], feeds)[0]
    return float(np.max(np.abs(ref - got)))
