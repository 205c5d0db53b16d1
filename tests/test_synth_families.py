"""Scene families of the synthetic world: each renders, is deterministic per seed and differs from
the others; the camera a drive records is the one it rendered (the road's depth below the horizon,
analytic for a pitched camera over a flat road); camera-response ops are identities at neutral."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.synth import SynthConfig, main, validate
from advo.pipeline.synth import appearance as ap
from advo.pipeline.synth.families import FAMILIES, family

SIZE = (96, 32)


def _render(root, fam, seed=0, frames=3, **kw):
    conf = SynthConfig(out=str(root), seq="05", procedural=True, frames=frames, size=SIZE, seed=seed, family=fam,
                       workers=1, **kw)
    return main(conf)


def _frames(seq_dir, cam=2, n=3):
    return np.stack([cv2.imread(str(seq_dir / f"image_{cam}" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
                     for i in range(n)])


def _config(seq_dir) -> dict:
    from advo.depth.engine.config import load_yaml

    return load_yaml(seq_dir / "synth_config.yaml")


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    """family -> (seed 0 frames, seed 0 again, seed 1), each (3,H,W,3) uint8."""
    base = tmp_path_factory.mktemp("families")
    out = {}
    for name in FAMILIES:
        a = _frames(_render(base / f"{name}_a", name))
        b = _frames(_render(base / f"{name}_b", name))
        c = _frames(_render(base / f"{name}_c", name, seed=1))
        out[name] = (a, b, c)
    return out


def test_each_family_renders_deterministically_and_differs(renders):
    for name, (a, b, c) in renders.items():
        assert a.shape == (3, SIZE[1], SIZE[0], 3) and a.std() > 5, name  # a picture, not a flat colour
        np.testing.assert_array_equal(a, b, err_msg=name)  # same seed: same bytes
        assert np.abs(a.astype(int) - c).mean() > 2, name  # another seed: another world
    names = list(renders)
    for i, x in enumerate(names):
        for y in names[i + 1:]:
            assert np.abs(renders[x][0].astype(int) - renders[y][0]).mean() > 2, (x, y)


def test_streets_keeps_kittis_camera_and_writes_its_height(tmp_path):
    seq = _render(tmp_path, "streets", frames=1)
    conf = _config(seq)
    assert (conf["camera_height_m"], conf["camera_pitch_deg"], conf["focal_scale"]) == (1.65, 0.0, 1.0)
    assert conf["family"] == "streets"


def _straight_drive(path, n=30):
    rows = [f"1 0 0 0 0 1 0 0 0 0 1 {z:.1f}" for z in np.arange(n) * 1.0]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("fam,given", [("suburban", {}),
                                       ("open-road", {"camera_height_m": 1.43, "camera_pitch_deg": 1.2}),
                                       ("city", {"camera_pitch_deg": -2.0})])
def test_recorded_camera_is_the_rendered_one(tmp_path, fam, given):
    """A flat straight road: at column cx, row v the road's depth is h / (cos(p) y - sin(p)),
    y = (v - cy) / fy, for a camera h over it pitched p nose up (rotation about x, y down)."""
    traj = _straight_drive(tmp_path / "straight.txt")
    W, H = 160, 96
    seq = main(SynthConfig(out=str(tmp_path / "out"), seq="07", trajectory=str(traj), frames=2, size=(W, H),
                           family=fam, workers=1, **given))
    conf = _config(seq)
    h, p = conf["camera_height_m"], math.radians(conf["camera_pitch_deg"])
    for key, value in given.items():
        assert conf[key] == value
    assert 1.4 <= h <= 1.9 and abs(conf["camera_pitch_deg"]) <= 2.0
    line = next(row for row in (seq / "calib.txt").read_text().splitlines() if row.startswith("P2:"))
    P2 = np.array(line.split()[1:], dtype=float).reshape(3, 4)
    fx, fy, cx, cy = P2[0, 0], P2[1, 1], P2[0, 2], P2[1, 2]
    assert fx / W == pytest.approx(718.856 / 1241 * conf["focal_scale"], rel=1e-6)
    depth = cv2.imread(str(seq / "depth_2" / "000000.png"), cv2.IMREAD_UNCHANGED).astype(float) / 256.0
    u = int(round(cx))
    assert abs(u - cx) < 0.5
    rows = np.arange(H)
    y = (rows - cy) / fy
    denom = math.cos(p) * y - math.sin(p)
    near = denom > 0.08  # rows that see the road within ~20 m
    # The column is half a pixel off cx at most: a ray's x does not change where it meets a flat road.
    # The road lies h below the camera, lowered by at most path.BIAS_M (1 cm) along the drive; the
    # depth PNG rounds to 1/256 m, i.e. the height by up to denom / 512.
    est = depth[near, u] * denom[near]
    slack = denom[near] / 512 + 1e-6
    assert ((est >= h - slack) & (est <= h + 0.01 + slack)).all(), np.c_[rows[near], est]
    pose0 = np.array((seq.parents[1] / "poses" / "07.txt").read_text().split()[:12], dtype=float).reshape(3, 4)
    R = np.array([[1, 0, 0], [0, math.cos(p), -math.sin(p)], [0, math.sin(p), math.cos(p)]])
    np.testing.assert_allclose(pose0[:, :3], R, atol=1e-9)  # the written pose is the pitched camera


def test_camera_draws_stay_in_their_ranges():
    for fam in ("suburban", "open-road", "city"):
        cams = [validate(SynthConfig(seq=str(s), procedural=True, family=fam, seed=s)) for s in range(12)]
        h = np.array([c.camera_height_m for c in cams])
        f = np.array([c.focal_scale for c in cams])
        assert ((1.4 <= h) & (h <= 1.9)).all() and h.std() > 0.05
        assert ((0.8 <= f) & (f <= 1.25)).all()
        assert all(-1.5 <= c.camera_pitch_deg <= 1.0 for c in cams)


def test_grey_renders_write_kittis_grey_cameras(tmp_path):
    seq = _render(tmp_path, "suburban", frames=2, grey=True)
    assert not (seq / "image_2").exists()
    for cam in (0, 1):
        img = cv2.imread(str(seq / f"image_{cam}" / "000001.png"), cv2.IMREAD_UNCHANGED)
        assert img.shape == (SIZE[1], SIZE[0]) and img.dtype == np.uint8 and img.std() > 5
        assert (seq / f"depth_{cam}" / "000001.png").is_file()
    d0 = cv2.imread(str(seq / "depth_0" / "000000.png"), cv2.IMREAD_UNCHANGED)
    d1 = cv2.imread(str(seq / "depth_1" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert (d0 > 0).mean() > 0.3 and not np.array_equal(d0, d1)  # two cameras 0.54 m apart


@pytest.mark.parametrize("extra,message", [({"family": "forest"}, "--family 'forest'"),
                                           ({"family": "city", "streets": "narrow"}, "streets family"),
                                           ({"camera_height_m": -1.0}, "camera_height_m -1.0")])
def test_bad_family_settings_are_input_errors(tmp_path, extra, message):
    with pytest.raises(InputError, match=message):
        main(SynthConfig(out=str(tmp_path), seq="01", procedural=True, frames=1, size=SIZE, **extra))
    assert not any(tmp_path.iterdir())


def test_family_layouts_are_in_their_ranges():
    from advo.pipeline.synth.path import RoadPath
    from advo.pipeline.synth.textures import build_textures
    from advo.pipeline.synth.trajectory import procedural
    from advo.pipeline.synth.world import World

    path = RoadPath(procedural(300, seed=2).source_poses)
    tx = build_textures([0, 0])
    worlds = {name: World(path, [2, 5], tx, family=family(name)) for name in FAMILIES}
    lots = {n: [lot for v in w._lots.values() for lot in v] for n, w in worlds.items()}
    assert all(lot["setback"] >= 6.0 and lot["floors"] <= 2 for lot in lots["suburban"])
    assert all(lot["floors"] >= 5 for lot in lots["city"]) and any(lot["shop"] for lot in lots["city"])
    assert len(lots["open-road"]) < len(lots["streets"]) / 4  # few buildings
    assert any(worlds["suburban"]._hedges.values()) and not any(worlds["streets"]._hedges.values())
    road = worlds["open-road"]
    assert any(road._rails.values()) and any(road._banks.values()) and not any(road._cars.values())
    far = [t["off"] for v in road._trees.values() for t in v]
    assert max(far) > 30 and max(far) <= 80 + 2 + 2  # woods reach 80 m beyond the shoulder (+ jitter + shoulder)
    city, streets = worlds["city"], worlds["streets"]
    assert sum(map(len, city._cars.values())) > sum(map(len, streets._cars.values()))
    heights = {n: [c["height"] for v in worlds[n]._cars.values() for c in v] for n in ("city", "streets")}
    assert max(heights["streets"]) <= 1.6 and 1.85 <= max(heights["city"]) <= 2.3  # vans in the city only


def test_appearance_ops_are_identities_at_neutral_and_hand_worked_elsewhere():
    rng = np.random.default_rng(0)
    img = rng.random((2, 5, 7, 3), dtype=np.float32)
    np.testing.assert_array_equal(ap.exposure(img, 1.0), img)
    np.testing.assert_array_equal(ap.gamma(img, 1.0), img)
    np.testing.assert_array_equal(ap.white_balance(img, (1.0, 1.0, 1.0)), img)
    np.testing.assert_array_equal(ap.vignetting(img, 0.0), img)
    assert ap.blur(img, 0.0) is img and ap.sensor_noise(img, 0.0, rng) is img
    frames = (img * 255).astype(np.uint8)
    assert ap.apply(frames, ap.Appearance(), rng) is frames
    # a non-neutral response that changes nothing in effect still round-trips uint8 exactly
    same = ap.Appearance(exposure=1.0 + 1e-9)
    np.testing.assert_array_equal(ap.apply(frames, same, rng), frames)
    # hand-worked values
    assert ap.gamma(np.full((1, 1, 3), 0.25, np.float32), 2.0)[0, 0, 0] == pytest.approx(0.5)
    v = ap.vignetting(np.ones((3, 5, 3), np.float32), 0.3)
    assert v[1, 2, 0] == 1.0 and v[0, 0, 0] == pytest.approx(0.7) and v[0, 2, 0] == pytest.approx(1 - 0.3 / 2)
    assert ap.to_grey(np.array([[255, 0, 0], [0, 255, 0], [10, 10, 10]], np.uint8)).tolist() == [76, 150, 10]
    b = ap.blur(np.pad(np.ones((1, 1, 3), np.float32), ((5, 5), (5, 5), (0, 0))), 1.0)
    assert b.sum() == pytest.approx(3.0, rel=1e-3) and b[5, 5, 0] == pytest.approx(1 / (2 * math.pi), rel=0.05)
    noisy = ap.sensor_noise(np.zeros((200, 200, 3), np.float32), 0.02, np.random.default_rng(1))
    assert noisy.std() == pytest.approx(0.02, rel=0.05)


@pytest.mark.parametrize("fam", ["suburban", "open-road", "city"])
def test_the_car_never_drives_through_a_familys_objects(shared_dir, tmp_path, fam):
    """Along KITTI 00's first turns and crossings (re-driven streets: frames 0-900) hedges, shop fronts,
    guard rails, embankments and woods keep out of the car's volume, like the streets' objects."""
    from advo.pipeline.synth import Session

    from _synth_clear import assert_clear

    s = Session(SynthConfig(out=str(tmp_path), seq="00", trajectory=str(shared_dir / "kitti/poses/00.txt"), frames=900,
                            size=(32, 16), family=fam, seed=1))
    extras = s.world._hedges if fam == "suburban" else s.world._rails if fam == "open-road" else s.world._lots
    assert any(extras.values())
    heading = np.unwrap(np.arctan2(s.traj.poses[:, 0, 2], s.traj.poses[:, 2, 2]))
    turning = np.flatnonzero(np.abs(np.gradient(heading)) > 0.02)[::20]
    assert len(turning) >= 5
    assert assert_clear(s, list(turning[:8]) + list(range(0, 900, 100))) >= 12


def test_camera_response_is_the_same_whatever_the_worker_split(tmp_path):
    """Sensor noise is seeded per frame: two render processes (blocks of 8 frames) write the bytes one does."""
    one = _frames(_render(tmp_path / "one", "city", frames=17), n=17)
    conf = SynthConfig(out=str(tmp_path / "two"), seq="05", procedural=True, frames=17, size=SIZE, family="city",
                       workers=2)
    np.testing.assert_array_equal(_frames(main(conf), n=17), one)


def test_shadows_change_the_light_and_nothing_else(tmp_path, renders):
    """--shadows under a sunny sky (seed 0 of sequence 05): darker pixels only, the same depth."""
    seq = _render(tmp_path / "sh", "suburban", shadows=True)
    lit, shaded = renders["suburban"][0].astype(int), _frames(seq).astype(int)
    assert (shaded <= lit + 1).all() and (shaded < lit - 10).any()  # (+1: the response's rounding)
    plain = _render(tmp_path / "plain", "suburban")
    for cam in (2, 3):
        a, b = (cv2.imread(str(d / f"depth_{cam}" / "000002.png"), cv2.IMREAD_UNCHANGED) for d in (seq, plain))
        np.testing.assert_array_equal(a, b)


def test_pitched_poses_rebase_to_the_first_pitched_camera(tmp_path):
    """With a pitch, the written rows are the tilted cameras: re-based, the first is the identity and
    the others are the motion between tilted cameras, inv(T0 R) T_i R (R the pitch rotation)."""
    from advo.pipeline.synth.camera import pitch_matrix
    from advo.vo.pose_io import read_kitti_poses

    traj = _straight_drive(tmp_path / "straight.txt")
    lines = traj.read_text().splitlines()
    lines[5] = "0.9950041653 0 0.0998334166 0.3 0 1 0 0 -0.0998334166 0 0.9950041653 5.0"  # a yawed frame
    traj.write_text("\n".join(lines) + "\n")
    conf = SynthConfig(out=str(tmp_path / "out"), seq="03", trajectory=str(traj), start=2, frames=4, size=SIZE,
                       family="city", camera_pitch_deg=1.5, rebase=True, workers=1)
    main(conf)
    written = read_kitti_poses(tmp_path / "out" / "poses" / "03.txt")
    src, R = read_kitti_poses(traj)[2:6], pitch_matrix(1.5)
    want = np.linalg.inv(src[0] @ R) @ src @ R
    np.testing.assert_allclose(written, want, atol=1e-9)
    np.testing.assert_array_equal(written[0], np.eye(4))
