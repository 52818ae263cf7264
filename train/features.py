"""The LeRobot features of a cyberpilot dataset: one definition for the converter (which
writes them) and the trainer (which reads them).

Names, order and units of the vector features are deploy.contract's (STATE_NAMES,
SETPOINT_NAMES, ACTION_NAMES, and ATTITUDE_NAMES for `observation.attitude` where the
recordings have it), so a model trained on a dataset can be checked against the
drone that flies it. `control_source` says who had authority at the frame (CONTROL_SOURCES
index); `takeover` is 1 on the frame at which the human took the sticks back from the
cyber pilot (channel 8 went low while engaged), 0 otherwise.

Intervention features (`dataset_features(interventions=True)`, flights where a policy flew
with a human on channel 8: HG-DAgger), named as lerobot 0.6.1's HIL-SERL names them: extra
per-frame data under `complementary_info.<key>` (lerobot.rl.buffer reads them back as a
transition's complementary_info), `is_intervention` (lerobot.teleoperators.utils.TeleopEvents.
IS_INTERVENTION) and `teleop_action` (lerobot.processor.hil_processor.TELEOP_ACTION_KEY):

    complementary_info.is_intervention   1 where the human flew after taking the sticks from
                                         the cyber pilot (a takeover) until it handed back
    complementary_info.teleop_action     the human's sticks (the receiver's frames), every frame
    complementary_info.policy_action     the policy's would-be sticks after its guard: what it
                                         flew, or in shadow what it would have flown
    complementary_info.policy_action_known   1 where policy_action is known (0: the value is 0)
    complementary_info.handback          1 on the frame the human handed the sticks back
    complementary_info.expert_action     the privileged expert's sticks (the sim's PID on the
                                         true pose: DAgger labels), 0 where unknown
    complementary_info.expert_action_known   1 where expert_action is known
"""

from __future__ import annotations

from deploy.contract import ACTION_NAMES, ATTITUDE_NAMES, SETPOINT_NAMES, STATE_NAMES

DEFAULT_FPS = 50
# lerobot's video decoder: torchcodec needs the system's FFmpeg shared libraries, which a pip
# install does not bring; PyAV ships its own (lerobot falls back to it anyway, with a warning)
VIDEO_BACKEND = "pyav"
# {"repo_id": ...} in a dataset folder: LeRobot keeps no repo id in a local dataset, `convert --repo-id` does
REPO_ID_FILE = "meta/cyberpilot.json"
IMAGE_KEY = "observation.images.fpv"
# the T265's roll, pitch and their rates (deploy.contract ATTITUDE_NAMES), in datasets converted
# from recordings that have them (train.convert ConvertConfig.attitude)
ATTITUDE_KEY = "observation.attitude"
# who had authority at a frame, by index (pilot.midlevel.command_link.Authority names, lower case)
CONTROL_SOURCES = ("human", "pid", "policy")


INTERVENTION = "complementary_info.is_intervention"
TELEOP_ACTION = "complementary_info.teleop_action"
POLICY_ACTION = "complementary_info.policy_action"
POLICY_ACTION_KNOWN = "complementary_info.policy_action_known"
HANDBACK = "complementary_info.handback"
EXPERT_ACTION = "complementary_info.expert_action"
EXPERT_ACTION_KNOWN = "complementary_info.expert_action_known"


def intervention_features() -> dict:
    """The intervention features (module doc), as LeRobotDataset.create wants them."""
    def flag(name: str, dtype: str = "float32") -> dict:
        return {"dtype": dtype, "shape": (1,), "names": [name.split(".", 1)[1]]}

    def sticks() -> dict:
        return {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)}

    return {INTERVENTION: flag(INTERVENTION), TELEOP_ACTION: sticks(), POLICY_ACTION: sticks(),
            POLICY_ACTION_KNOWN: flag(POLICY_ACTION_KNOWN), HANDBACK: flag(HANDBACK, "int64"),
            EXPERT_ACTION: sticks(), EXPERT_ACTION_KNOWN: flag(EXPERT_ACTION_KNOWN)}


def dataset_features(with_video: bool = True, image_shape: tuple[int, int, int] = (96, 128, 3),
                     interventions: bool = False, attitude: bool = False) -> dict:
    """The `features` argument of LeRobotDataset.create. image_shape: (height, width, 3).
    interventions: with the intervention features (the module doc); attitude: with
    observation.attitude."""
    f = {
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)},
        "observation.setpoint": {"dtype": "float32", "shape": (len(SETPOINT_NAMES),), "names": list(SETPOINT_NAMES)},
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
        "control_source": {"dtype": "int64", "shape": (1,), "names": ["control_source"]},
        "takeover": {"dtype": "int64", "shape": (1,), "names": ["takeover"]},
    }
    if attitude:
        f[ATTITUDE_KEY] = {"dtype": "float32", "shape": (len(ATTITUDE_NAMES),), "names": list(ATTITUDE_NAMES)}
    if interventions:
        f.update(intervention_features())
    if with_video:
        f[IMAGE_KEY] = {"dtype": "video", "shape": image_shape, "names": ["height", "width", "channels"]}
    return f


REQUIRED_FEATURES = ("observation.state", "observation.setpoint", "action")
