"""The train package's `cyberpilot` subcommands (named in pyproject.toml's
"cyberpilot.commands" entry points; pilot.subcommand says how they are read)."""

from pilot.subcommand import Subcommand

DEMO = Subcommand("the main job: demonstrations -> dataset -> policy -> ONNX -> validation -> report",
                  "train.demo:configure", extras=("train", "sim"))
CONVERT = Subcommand("convert MCAP recordings to a LeRobot dataset", "train.cli_data:configure_convert",
                     extras=("train",))
DATASET = Subcommand("describe, check or plot a LeRobot dataset", "train.cli_data:configure_dataset",
                     extras=("train",))
TRAIN = Subcommand("train a policy on a LeRobot dataset (behaviour cloning, CPU)", "train.cli_policy:configure_train",
                   extras=("train",))
EXPORT = Subcommand("export a checkpoint to ONNX with its contract", "train.cli_policy:configure_export",
                    extras=("train",))
EVAL = Subcommand("evaluate a policy in the sim through the whole stack", "train.cli_policy:configure_eval",
                  extras=("train", "sim"))
POLICY_SYNTH = Subcommand("write a small synthetic ONNX policy with a contract (test models; no torch)",
                          "train.cli_policy:configure_synth", extras=("train",))
IMPROVE = Subcommand("learn from the pilot's takeovers: rounds of supervised flights -> aggregate -> retrain -> evaluate",
                     "train.cli_improve:configure_improve", extras=("train", "sim"))
