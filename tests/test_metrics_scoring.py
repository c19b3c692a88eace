"""mospa.evaluation.metrics.scoring: a prediction is judged by its rotations, not by its position channels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mospa.body.joints import NUM_JOINTS, PARENTS
from mospa.body.rotations import axis_angle_to_matrix, matrix_to_6d
from mospa.body.skeleton import Skeleton
from mospa.evaluation.metrics.scoring import scored_motion, scoring_of


def numpy_fk(rotmats: np.ndarray, root: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(T, 25, 3, 3) local rotations, (T, 3) root position -> (T, 25, 3), one joint at a time."""
    t = rotmats.shape[0]
    out = np.zeros((t, NUM_JOINTS, 3))
    glob = np.zeros((t, NUM_JOINTS, 3, 3))
    for j in range(NUM_JOINTS):
        p = PARENTS[j]
        if p < 0:
            glob[:, j], out[:, j] = rotmats[:, j], root
        else:
            glob[:, j] = glob[:, p] @ rotmats[:, j]
            out[:, j] = out[:, p] + np.einsum("tab,b->ta", glob[:, p], rest[j] - rest[p])
    return out


def disagreeing_prediction(t=12, seed=0):
    """A 300-d prediction whose rotations and root say one body and whose position and velocity
    channels say another (positions shifted and shuffled, velocities noise)."""
    g = torch.Generator().manual_seed(seed)
    rot = axis_angle_to_matrix(0.4 * torch.randn(t, NUM_JOINTS, 3, generator=g, dtype=torch.float64))
    root = torch.cumsum(0.02 * torch.randn(t, 3, generator=g, dtype=torch.float64), 0) + torch.tensor([0.0, 0.9, 0.0])
    vec = torch.zeros(t, 300, dtype=torch.float64)
    vec[:, 0:3] = root
    vec[:, 3:75] = 0.5 * torch.randn(t, 72, generator=g, dtype=torch.float64)
    vec[:, 75:225] = matrix_to_6d(rot).reshape(t, 150)
    vec[:, 225:300] = torch.randn(t, 75, generator=g, dtype=torch.float64)
    return vec, rot, root


def test_fk_scoring_rebuilds_positions_and_velocities_from_the_rotations():
    sk = Skeleton.default()
    vec, rot, root = disagreeing_prediction()
    want = numpy_fk(rot.numpy(), root.numpy(), sk.rest_joints.numpy())
    got = scored_motion(vec.float()[None], sk, "fk")[0].double()
    assert got.dtype == torch.float64 and scored_motion(vec.float(), sk).dtype == torch.float32
    np.testing.assert_allclose(got[:, :75].reshape(-1, NUM_JOINTS, 3).numpy(), want, atol=2e-5)
    vel = np.concatenate([want[1:] - want[:-1], np.zeros_like(want[:1])])  # per 30-fps frame, last zero
    np.testing.assert_allclose(got[:, 225:].reshape(-1, NUM_JOINTS, 3).numpy(), vel, atol=4e-5)
    np.testing.assert_allclose(got[:, 75:225].numpy(), vec[:, 75:225].numpy(), atol=1e-6)
    # the channels the network wrote for positions and velocities played no part
    other = vec.clone()
    other[:, 3:75] += 1.0
    other[:, 225:] *= -3.0
    torch.testing.assert_close(scored_motion(other, sk), scored_motion(vec, sk))
    # raw scoring keeps them
    assert torch.equal(scored_motion(vec, sk, "raw"), vec)
    with pytest.raises(ValueError, match="eval.scoring"):
        scored_motion(vec, sk, "positions")


def test_scoring_of_a_config():
    from mospa.config import compose

    assert scoring_of(compose([])) == "fk"
    assert scoring_of(compose(["eval.scoring=raw"])) == "raw"
    assert scoring_of({"eval": {}}) == "fk"  # a run config from before the key
    with pytest.raises(ValueError):
        scoring_of(compose(["eval.scoring=nope"]))
