"""advo.vo.mirror: frames mirrored about the principal point (hand-worked rows, and the analytic disparity of a plane
against that of the mirrored plane)."""
import numpy as np
import pytest
import torch

from advo.vo.mirror import mirror_frames, principal_axis


def test_the_centre_axis_is_a_plain_flip_and_another_axis_keeps_its_column():
    x = torch.arange(8.0).view(1, 8)
    assert torch.equal(mirror_frames(x, 0.5), x.flip(-1))
    # principal point at pixel 3 of 8: column 3 stays, 2 <-> 4, ...; column 7 would read -1, the edge
    assert mirror_frames(x, principal_axis(3.0, 8)).tolist() == [[6.0, 5.0, 4.0, 3.0, 2.0, 1.0, 0.0, 0.0]]
    # half a pixel further left: every column reads between two
    assert mirror_frames(x, principal_axis(2.5, 8)).tolist() == [[5.0, 4.0, 3.0, 2.0, 1.0, 0.0, 0.0, 0.0]]
    assert mirror_frames(x, principal_axis(2.75, 8))[0].tolist() == pytest.approx([5.5, 4.5, 3.5, 2.5, 1.5, 0.5, 0.0, 0.0])
    assert principal_axis(319.5, 640) == 0.5
    for bad in (0.2, 0.8):
        with pytest.raises(ValueError, match="middle half"):
            mirror_frames(x, bad)
    assert principal_axis(700.0, 640) > 1  # computed; mirror_frames and PosePredictor refuse such an axis


def test_mirroring_a_planes_disparity_about_the_principal_point_gives_the_mirrored_planes():
    """Disparity of the plane n . X = d at pixel (u, v) is proportional to n . ((u - cx) / fx, (v - cy) / fy, 1) / d;
    the world mirrored in x has n = (-a, b, c). With KITTI's off-centre principal point, mirroring about it gives the
    mirrored plane's disparity; a plain flip does not."""
    W, H, fx, fy, cx, cy = 64, 16, 60.0, 60.0, 29.3, 7.6  # cx 2.2 px left of the centre (31.5), KITTI's offset is 1 %
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))

    def disparity(n):
        return (n[0] * (u - cx) / fx + n[1] * (v - cy) / fy + n[2]) / 10.0

    wall, mirrored_wall = (0.8, 0.1, 0.3), (-0.8, 0.1, 0.3)
    mirrored = mirror_frames(torch.from_numpy(disparity(wall)), principal_axis(cx, W)).numpy()
    inner = slice(0, W - 6)  # the columns whose mirror image lies inside the frame (2 cx - u >= 0)
    np.testing.assert_allclose(mirrored[:, inner], disparity(mirrored_wall)[:, inner], atol=1e-12)
    plain = np.flip(disparity(wall), -1)
    assert np.abs(plain[:, inner] - disparity(mirrored_wall)[:, inner]).min() > 0.005  # 2 x 2.2 px x 0.8 / 60 / 10 everywhere
