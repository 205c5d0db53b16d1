"""`advo.vo.dataset.facing_disparity`: how near the surface a frame faces, from its central half."""
import numpy as np
import pytest

from advo.vo.dataset import facing_disparity


def test_facing_disparity_is_the_median_of_the_central_half():
    frame = np.ones((8, 16), np.float32)  # the border (1.0) must not count
    frame[2:6, 4:12] = np.arange(32).reshape(4, 8)  # the centre's 32 values: median 15.5
    assert facing_disparity(frame) == 15.5
    assert facing_disparity(frame[None]) == 15.5  # (C, H, W): the first channel
    with pytest.raises(ValueError, match="facing_disparity"):
        facing_disparity(np.zeros(5))
