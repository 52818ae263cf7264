"""ACT's inference (one chunk from one observation) as ONNX, its parity with lerobot's own
torch path, and what our contract (deploy.contract) says about it.

    report = export_act_chunk("runs/act", "runs/act/act_chunk.onnx")

The graph has the contract's inputs: "state" [B, 1, 8] (STATE_NAMES, T265 frame, SI units),
"setpoint" [B, 1, 8] (declared, never read: the visual task's policies do not see the goal)
and "image" [B, 3, h, w] (RGB 0..1, the checkpoint's size), and one output "action_chunk"
[B, chunk_size, 4]: the sticks (ACTION_NAMES) for the next chunk_size dataset frames. The
checkpoint's own processors are traced into it (the preprocessor's normalizer with its
dataset stats, ACT's model in eval mode: the VAE encoder is not used at inference, the latent
is zero; the postprocessor's unnormalizer), so the graph takes raw inputs as our policies'
graphs do. Parity: onnxruntime against lerobot's path (prepare_observation_for_inference ->
preprocessor -> predict_action_chunk -> postprocessor) on rows of the training dataset read
by lerobot's LeRobotDataset.

The contract cannot carry this graph as it stands (`contract_findings`, each a refusal our
loader gives, deploy.runtime.load_session): the policy types are mlp, history, cnn; the
output must be "action" [B, 4], one action per call; and the runtime calls the graph on every
tick, keeping no queue. What it would need is in CONTRACT_NEEDS.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np

from train.features import IMAGE_KEY
from train.lerobot_policy import STATE_KEY, LerobotCheckpointError, load_lerobot

OPSET = 17

CONTRACT_NEEDS = (
    "a policy type for chunking policies ('act'): POLICY_TYPES is ('mlp', 'history', 'cnn')",
    ("a chunk output: 'action_chunk' [B, chunk_size, 4] beside or instead of 'action' [B, 4], with chunk_size and "
     "n_action_steps in the contract (steps flown from one chunk before the next inference), each step 1 / rate_hz s"),
    ("a runtime queue (deploy.runtime): infer when it is empty, pop one step per 1 / rate_hz s of policy time, hold "
     "it between ticks, empty it on engage and on any breach; the guard checks every popped step as it does an action"),
    ("freshness rules for open-loop steps: the popped steps were planned from an image up to "
     "n_action_steps / rate_hz s old (0.1 s here), so max_image_age_s applies at the inference, and a stale camera "
     "must also empty the queue"),
    ("a deadline per inference rather than per tick: one chunk takes far longer than the 5 ms tick deadline "
     "(the export report's ort_chunk_ms) while the other ticks take microseconds; on board that means an inference "
     "started ahead of the queue running dry (lerobot's async inference) or a chunk deadline in the watchdog"),
)


def _graph(policy, pre, post):
    import torch

    class ActChunkGraph(torch.nn.Module):
        """(state [B, 1, 8], setpoint [B, 1, 8] unread, image [B, 3, h, w] RGB 0..1) ->
        action_chunk [B, chunk_size, 4] sticks, through the checkpoint's processors."""

        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(self, state, setpoint, image):
            batch = pre({STATE_KEY: state[:, -1, :], IMAGE_KEY: image})
            return post(self.policy.predict_action_chunk(batch))

    return ActChunkGraph().eval()


def _declare_setpoint(model, h: int, w: int) -> None:
    """The exporter drops the unread "setpoint" input: declare the contract's three inputs."""
    import onnx

    have = {i.name: i for i in model.graph.input}
    shapes = {"state": ["batch", 1, 8], "setpoint": ["batch", 1, 8], "image": ["batch", 3, h, w]}
    inputs = [have.get(n) or onnx.helper.make_tensor_value_info(n, onnx.TensorProto.FLOAT, shapes[n])
              for n in ("state", "setpoint", "image")]
    del model.graph.input[:]
    model.graph.input.extend(inputs)


def contract_findings(onnx_path: Path, info) -> list[dict]:
    """What deploy.runtime.load_session says of the graph under the contract it would need: as
    an 'act' policy (its true type), and as if it were a 'cnn' image policy (the next check)."""
    import onnx

    from deploy.contract import ContractError, ImageSpec, PolicyContract
    from deploy.runtime import PolicyLoadError, load_session

    h, w = info.image_size
    image = {"key": IMAGE_KEY, "height": h, "width": w, "channels": "RGB", "scale": 1 / 255, "rate_hz": 30.0,
             "resize": "area"}
    out = []
    for policy_type in ("act", "cnn"):
        contract = {"policy_type": policy_type, "rate_hz": info.rate_hz, "history": 1, "image": image,
                    "source_dataset": "", "version": 1}
        try:
            PolicyContract(**{**contract, "image": ImageSpec(**image)})
            built = ""
        except ContractError as e:
            built = str(e)
        model = onnx.load(str(onnx_path))
        entry = model.metadata_props.add()
        entry.key, entry.value = "cyberpilot.contract", json.dumps(contract)
        tmp = onnx_path.with_name(f"{onnx_path.stem}.as_{policy_type}.onnx")
        onnx.save(model, str(tmp))
        try:
            load_session(tmp)
            refused = ""
        except PolicyLoadError as e:
            refused = str(e).replace(str(tmp), tmp.name)
        finally:
            tmp.unlink()
        out.append({"as_policy_type": policy_type, "contract_error": built, "load_session_error": refused})
    return out


def export_act_chunk(checkpoint: str | Path, out_path: str | Path, samples: int = 16, opset: int = OPSET) -> dict:
    """Write the chunk graph (module doc) at out_path; parity and timings on `samples` rows of
    the training dataset; the contract's findings. Returns the report (JSON-ready)."""
    import onnx
    import onnxruntime as ort
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.utils import prepare_observation_for_inference

    from deploy.runtime import session_options
    from train.features import VIDEO_BACKEND

    policy, pre, post, info = load_lerobot(checkpoint)
    if info.policy_type != "act":
        raise LerobotCheckpointError(f"{info.path}: export_act_chunk exports ACT, this is {info.policy_type!r}")
    if info.image_size is None or set(info.inputs) != {STATE_KEY, IMAGE_KEY}:
        raise LerobotCheckpointError(f"{info.path}: the chunk graph takes observation.state and {IMAGE_KEY}; "
                                     f"the policy reads {list(info.inputs)}")
    h, w = info.image_size
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    graph = _graph(policy, pre, post)
    example = (torch.zeros(1, 1, 8), torch.zeros(1, 1, 8), torch.full((1, 3, h, w), 0.5))
    tmp = out.with_name(out.name + ".tmp")
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript tracer's notes on lerobot's Python-side checks
        torch.onnx.export(graph, example, str(tmp), input_names=["state", "setpoint", "image"],
                          output_names=["action_chunk"], opset_version=opset, dynamo=False)  # fmt: skip
    model = onnx.load(str(tmp))
    tmp.unlink()
    _declare_setpoint(model, h, w)
    model.producer_name = "cyberpilot"
    model.doc_string = f"lerobot {info.policy_type} chunk ({info.chunk_size} steps at {info.rate_hz:g} Hz) from {info.path}"
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(out))

    train_cfg = json.loads((Path(info.path) / "train_config.json").read_text())["dataset"]
    ds = LeRobotDataset(train_cfg["repo_id"], root=train_cfg["root"], video_backend=VIDEO_BACKEND)
    rows = np.linspace(0, len(ds) - 1, samples).astype(int)
    sess = ort.InferenceSession(out.read_bytes(), session_options(1), providers=["CPUExecutionProvider"])
    diffs, t_torch, t_ort = [], [], []
    for i in rows:
        item = ds[int(i)]
        state = item[STATE_KEY].numpy().astype(np.float32)
        image = item[IMAGE_KEY].numpy().astype(np.float32)  # [3, h, w] RGB 0..1, as lerobot-train fed it
        t0 = time.perf_counter()
        with torch.inference_mode():
            batch = prepare_observation_for_inference({STATE_KEY: state.copy()}, torch.device("cpu"))
            batch[IMAGE_KEY] = torch.from_numpy(image)[None]
            ref = post(policy.predict_action_chunk(pre(batch))).numpy()
        t1 = time.perf_counter()
        got = sess.run(["action_chunk"], {"state": state[None, None], "setpoint": np.zeros((1, 1, 8), np.float32),
                                          "image": image[None]})[0]  # fmt: skip
        t2 = time.perf_counter()
        diffs.append(float(np.max(np.abs(ref - got))))
        t_torch.append(t1 - t0)
        t_ort.append(t2 - t1)
    return {"onnx": str(out), "bytes": out.stat().st_size, "checkpoint": info.path, "samples": len(rows),
            "output": ["batch", info.chunk_size, 4], "parity_max_abs": max(diffs),
            "torch_chunk_ms_p50": 1e3 * float(np.median(t_torch[1:] or t_torch)),
            "ort_chunk_ms_p50": 1e3 * float(np.median(t_ort[1:] or t_ort)),
            "contract": contract_findings(out, info), "contract_needs": list(CONTRACT_NEEDS)}
