"""`advo.vo.dataset.with_turns_repeated`: the turning triples of a drive (from its targets, frames unread) appended
again, and the trainer's ``turn_copies`` training on them."""
import numpy as np
import pytest
from torch.utils.data import ConcatDataset

from advo.vo.dataset import (TURN_SHARE, TripleDataset, dataset_facing_disparity, dataset_targets, facing_disparity,
                        with_near_turns_repeated, with_turns_repeated)
from advo.vo.geometry import euler_to_matrix, to_homogeneous
from advo.vo.sources import ArraySequence

N = 12
# straight, then turning ever faster from frame 6 on (0.02, 0.04, ... rad/frame)
RATE = np.where(np.arange(N) >= 6, 0.02 * (np.arange(N) - 5), 0.0)


def _drive(gain: float) -> np.ndarray:
    yaw = np.cumsum(gain * RATE)
    return to_homogeneous(euler_to_matrix(np.stack([np.zeros(N), yaw, np.zeros(N)], 1)),
                          np.stack([np.zeros(N), np.zeros(N), np.arange(N) * 1.0], 1))


def _data():
    seq = ArraySequence(np.zeros((N, 4, 8), np.float32))
    # the second drive turns 1.5x as fast: no two triples share a largest |yaw|
    return ConcatDataset([TripleDataset(seq, _drive(1.0), True, (8, 4)), TripleDataset(seq, _drive(1.5), True, (8, 4))])


def test_the_triples_with_the_largest_yaw_are_appended_copies_times():
    data = _data()  # 20 triples: the top 20 % are 4
    assert with_turns_repeated(data, 0) is data
    more = with_turns_repeated(data, 2)
    assert len(more) - len(data) == 2 * int(np.ceil(TURN_SHARE * len(data)))
    largest = np.abs(dataset_targets(data)[0][:, :, 1]).max(1)
    repeated = np.abs(dataset_targets(more)[0][len(data):, :, 1]).max(1)
    top4 = np.sort(largest)[-4:]
    np.testing.assert_allclose(np.sort(repeated), np.sort(np.concatenate([top4, top4])))
    assert repeated.min() > 0.1  # the fastest turns only: none of the straight triples
    assert more[len(data)]["index"] == data[int(np.argmax(largest >= top4[0]))]["index"]  # items, not just targets


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="copies"):
        with_turns_repeated(_data(), -1)
    with pytest.raises(ValueError, match="share"):
        with_turns_repeated(_data(), 1, share=0.0)


def _near_data():
    """The 10 triples of `_drive(1.0)` on frames whose central disparity is the frame's index (0..11) / 100,
    its border 1.0 (which the central-half median must ignore)."""
    frames = np.ones((N, 8, 16), np.float32)
    for i in range(N):
        frames[i, 2:6, 4:12] = i / 100
    return TripleDataset(ArraySequence(frames), _drive(1.0), True, (16, 8))


def test_facing_disparity_is_the_median_of_the_central_half():
    frame = np.zeros((8, 16), np.float32)
    frame[2:6, 4:12] = np.arange(32).reshape(4, 8)  # the centre's 32 values: median 15.5
    assert facing_disparity(frame) == 15.5
    assert facing_disparity(frame[None]) == 15.5
    np.testing.assert_allclose(dataset_facing_disparity(_near_data()), np.arange(N - 2) / 100)
    with pytest.raises(ValueError, match="facing_disparity"):
        facing_disparity(np.zeros(5))


def test_near_turns_are_the_turning_triples_facing_the_nearest_surfaces():
    data = _near_data()  # triples t = 0..9 turn ever faster from t = 4 on and face ever nearer surfaces
    assert with_near_turns_repeated(data, 0) is data
    # top half by |yaw|: t = 5..9; top 30 % by facing disparity: t = 7..9 -> both: 7, 8, 9
    more = with_near_turns_repeated(data, 2, turn_share=0.5, near_share=0.3)
    assert [more[k]["index"] for k in range(len(data), len(more))] == [7, 8, 9, 7, 8, 9]
    # nearness alone is not enough: the nearest triple that does not turn is never repeated
    straight = TripleDataset(data.frames, _drive(0.0), True, (16, 8))
    assert len(with_near_turns_repeated(ConcatDataset([straight, data]), 1, turn_share=0.25, near_share=0.5)) == 20 + 5
    with pytest.raises(ValueError, match="near_share"):
        with_near_turns_repeated(data, 1, near_share=0.0)
    with pytest.raises(ValueError, match="copies"):
        with_near_turns_repeated(data, -1)


def test_facing_disparity_follows_subsets_and_refuses_pair_maps():
    from torch.utils.data import Subset

    data = _near_data()
    np.testing.assert_allclose(dataset_facing_disparity(Subset(data, [9, 2, 5])), [0.09, 0.02, 0.05])

    class Flow:  # a pair sequence (flow): pair(i, j) maps, nothing faces a surface
        shape = (8, 16)

        def __len__(self):
            return N

        def pair(self, i, j):
            return np.zeros((2, 8, 16), np.float32)

    with pytest.raises(TypeError, match="pair maps"):
        dataset_facing_disparity(TripleDataset(Flow(), _drive(1.0), True, (16, 8)))
