import math

import numpy as np
import pytest
import torch

from pilot.highlevel.frames import t265_to_heading, wrap_angle
from train.policies import N_FEATURES, HistoryPolicy, MlpPolicy, build_policy, observation_features


def _rand(n, rng):
    s = torch.tensor(rng.normal(size=(n, 8)), dtype=torch.float32)
    p = torch.tensor(rng.normal(size=(n, 8)), dtype=torch.float32)
    s[:, 6] = torch.tensor(rng.uniform(-3.1, 3.1, n))
    p[:, 3] = torch.tensor(rng.uniform(-3.1, 3.1, n))
    return s, p


def test_features_match_pilot_frames():
    rng = np.random.default_rng(0)
    s, p = _rand(5, rng)
    f = observation_features(s, p).numpy()
    assert f.shape == (5, N_FEATURES)
    for i in range(5):
        psi = float(s[i, 6])
        np.testing.assert_allclose(f[i, 0:3], t265_to_heading((p[i, 0:3] - s[i, 0:3]).numpy(), psi), atol=1e-5)
        np.testing.assert_allclose(f[i, 3:6], t265_to_heading(s[i, 3:6].numpy(), psi), atol=1e-5)
        np.testing.assert_allclose(f[i, 6:9], t265_to_heading(p[i, 4:7].numpy(), psi), atol=1e-5)
        assert abs(f[i, 9] - wrap_angle(float(p[i, 3] - s[i, 6]))) < 1e-5 or abs(abs(f[i, 9]) - math.pi) < 1e-5


def test_features_do_not_depend_on_where_the_room_is():
    """Shifting both pose and setpoint, or turning everything about y, changes nothing."""
    rng = np.random.default_rng(1)
    s, p = _rand(4, rng)
    f0 = observation_features(s, p)
    s2, p2 = s.clone(), p.clone()
    s2[:, 0:3] += torch.tensor([3.0, -1.0, 2.0])
    p2[:, 0:3] += torch.tensor([3.0, -1.0, 2.0])
    torch.testing.assert_close(observation_features(s2, p2), f0, atol=1e-5, rtol=0)
    a = 0.7  # rotate the world about y by a: yaw + a; vectors turned by the same rotation
    c, sn = math.cos(a), math.sin(a)
    rot = torch.tensor([[c, 0, sn], [0, 1, 0], [-sn, 0, c]], dtype=torch.float32)  # heading_to_t265 at +a
    s3, p3 = s.clone(), p.clone()
    s3[:, 0:3], s3[:, 3:6] = s[:, 0:3] @ rot.T, s[:, 3:6] @ rot.T
    p3[:, 0:3], p3[:, 4:7] = p[:, 0:3] @ rot.T, p[:, 4:7] @ rot.T
    s3[:, 6] += a
    p3[:, 3] += a
    torch.testing.assert_close(observation_features(s3, p3), f0, atol=1e-4, rtol=0)


def test_output_is_bounded_and_normalization_is_in_the_state_dict():
    pol = MlpPolicy(hidden=(16,))
    pol.action_norm.set_stats([0, 0, 0, 0], [100, 100, 100, 100])  # huge outputs get clamped
    rng = np.random.default_rng(2)
    s, p = _rand(64, rng)
    out = pol(s[:, None], p[:, None])
    assert out.shape == (64, 4) and out.abs().max() <= 1.0
    keys = pol.state_dict().keys()
    assert {"obs_norm.mean", "obs_norm.std", "action_norm.mean", "action_norm.std"} <= set(keys)


def test_history_policy_uses_old_frames_and_mlp_only_the_newest():
    rng = np.random.default_rng(3)
    s, p = _rand(8, rng)
    S, P = s.reshape(2, 4, 8), p.reshape(2, 4, 8)
    h = HistoryPolicy(history=4, hidden=(16,))
    S2 = S.clone()
    S2[:, 0, 0] += 1.0
    assert not torch.allclose(h(S, P, normalized=True), h(S2, P, normalized=True))
    m = MlpPolicy(hidden=(16,))
    torch.testing.assert_close(m(S[:, -1:], P[:, -1:]), m(S2[:, -1:], P[:, -1:]))
    with pytest.raises(ValueError, match="takes 4 frames"):
        h(S[:, :2], P[:, :2])


def test_bad_types():
    with pytest.raises(ValueError, match="unknown policy type 'transformer'"):
        build_policy("transformer")
    with pytest.raises(ValueError, match="image_size must be at least 16 x 16"):
        build_policy("cnn", image_size=(8, 8))
    with pytest.raises(ValueError, match="history 1"):
        MlpPolicy(history=3)
