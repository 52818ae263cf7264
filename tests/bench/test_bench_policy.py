"""bench/bench_policy.py's image-tick row flies what the visual task's recipe exports (its own
past commands and the T265 attitude as inputs) through the guarded on-board tick, and compares
onnxruntime with torch eager on the same prepared inputs. (A runtime change once broke the
bench without any test noticing: its numbers are only worth something if it runs.)"""

from __future__ import annotations


def test_image_tick_bench_feeds_the_recipes_inputs_to_both_backends(tmp_path):
    from bench.bench_policy import cnn_policy_model, time_ticks

    module, path, contract = cnn_policy_model(tmp_path)
    assert contract.command_history == 4 and contract.attitude_names and contract.image is not None
    r = time_ticks(module, path, ticks=20)
    assert r["ticks"] == 20 and all(r[k] > 0 for k in ("ort_p50_us", "torch_p50_us", "ort_infer_p50_us"))
    # the same sticks from both (random weights: within 1e-3 of stick, see BENCHMARKS.md)
    assert r["max_abs_diff_sticks"] < 2e-3
