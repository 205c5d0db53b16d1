"""The synthetic world's parts: ray-cast depth and calibration against analytic scenes, clearance of
the car's volume along real and procedural drives, path queries, the procedural drive, textures."""
from __future__ import annotations

import numpy as np
import pytest

from advo.pipeline.synth import Session, SynthConfig
from advo.pipeline.synth.calib import make_rig
from advo.pipeline.synth.mesh import UV_PERIOD, MeshBuilder
from advo.pipeline.synth.path import RoadPath
from advo.pipeline.synth.render import Renderer, draw_lighting
from advo.pipeline.synth.textures import LEVELS, PAD, S, build_textures, sample
from advo.pipeline.synth.trajectory import CAMERA_HEIGHT, generate_drive, procedural
from advo.pipeline.synth.world import World
from _synth_clear import assert_clear as _assert_clear, car_rays as _car_rays  # noqa: E402


@pytest.fixture(scope="module")
def textures():
    return build_textures([0, 0])


def _renderer(textures, size=(160, 64)):
    rig = make_rig("odometry", size)
    return rig, Renderer(rig, textures, draw_lighting(np.random.default_rng(0)), lines=())


def _quad(b, x0, x1, y0, y1, z0, z1, tex=0):
    """Axis-aligned quad: constant z (z0 == z1) or constant y (y0 == y1)."""
    if z0 == z1:
        A, B, C, D = [x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0]
    else:
        A, B, C, D = [x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]
    b.quads(np.array([A]), np.array([B]), np.array([C]), np.array([D]), (0, 0), (1, 0), (1, 1), (0, 1), tex)


def test_depth_is_optical_axis_z_and_follows_the_calibration(textures):
    rig, r = _renderer(textures)
    W, H = rig.size
    K = rig.K
    b = MeshBuilder()
    _quad(b, -500, 500, -500, 500, 20.0, 20.0)  # a wall 20 m ahead
    _quad(b, 0.0, 50, -50, 50, 5.0, 5.0)  # a panel 5 m ahead, right of x = 0 (camera-0 frame)
    r.set_mesh(b.build())
    rgb, depth = r.render(np.eye(4))
    assert rgb.shape == (2, H, W, 3) and depth.shape == (2, H, W)
    vals = np.unique(np.round(depth, 4))
    np.testing.assert_allclose(vals, [5.0, 20.0], rtol=1e-6)  # z, not the ray length (corners would be > 20)
    for c, cam in enumerate((2, 3)):
        # x = 0 is at +tx in camera `cam`: the panel starts at u = cx + fx * tx / 5
        edge = K[0, 2] + K[0, 0] * rig.tx[cam] / 5.0
        first = np.argmax(depth[c, H // 2] < 10)
        assert first == int(np.ceil(edge)), (cam, first, edge)
    shift = np.argmax(depth[0, H // 2] < 10) - np.argmax(depth[1, H // 2] < 10)
    assert abs(shift - rig.fx * rig.baseline() / 5.0) <= 1.0  # disparity = fx B / z

    b = MeshBuilder()
    _quad(b, -500, 500, CAMERA_HEIGHT, CAMERA_HEIGHT, 0.0, 500.0)  # flat road 1.65 m below camera 0
    r.set_mesh(b.build())
    _, depth = r.render(np.eye(4))
    rows = np.arange(int(np.ceil(K[1, 2])) + 2, H)
    want = K[1, 1] * CAMERA_HEIGHT / (rows - K[1, 2])  # camera 2 and 3 sit at y = 0 like camera 0
    for c in range(2):
        np.testing.assert_allclose(depth[c, rows, W // 2], want, rtol=1e-5)
        assert (depth[c, : int(K[1, 2]) - 1] == 0).all()  # above the horizon: sky, no depth


def test_the_car_never_drives_through_anything(shared_dir, tmp_path):
    """Along KITTI 08 where it re-drives its first streets (1630-1840), its start (the GPS altitude
    artefact), a tight turn, and along a procedural drive with turns: the car's volume stays empty."""
    conf = SynthConfig(out=str(tmp_path), seq="08", trajectory=str(shared_dir / "kitti/poses/08.txt"),
                       start=0, frames=1900, size=(32, 16))
    s = Session(conf)
    assert _assert_clear(s, list(range(0, 140, 35)) + list(range(1630, 1841, 30)) + [60, 75]) == 14
    # the probe itself: a post 1 m ahead of the camera, at bumper height, is found
    T = s.traj.poses[1000]
    b = MeshBuilder()
    b.box(T[:3, :3] @ [0.3, 1.0, 1.0] + T[:3, 3], T[:3, :3][:, [2, 1, 0]], (0.1, 0.3, 0.1), 0)
    s.renderer.set_mesh(b.build())
    o, d = _car_rays(T)
    assert (s.renderer.cast(np.concatenate([o, d], 1).astype(np.float32))["t_hit"] < 1.0).any()
    conf = SynthConfig(out=str(tmp_path), seq="02", procedural=True, frames=900, size=(32, 16), seed=2)
    s = Session(conf)
    heading = np.unwrap(np.arctan2(s.traj.poses[:, 0, 2], s.traj.poses[:, 2, 2]))
    assert np.abs(np.diff(heading)).sum() > np.pi / 2  # the drive turns
    turning = np.flatnonzero(np.abs(np.gradient(heading)) > 0.01)[::25]
    assert _assert_clear(s, list(turning[:10]) + list(range(0, 900, 150))) >= 8


def _straight(n=200, step=1.0, back=False):
    z = np.arange(n) * step
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 2, 3] = z
    if back:  # there and back again, 3.5 m to the left, after a U-turn
        P2 = np.tile(np.eye(4), (n, 1, 1))
        P2[:, :3, :3] = np.diag([-1.0, 1.0, -1.0])
        P2[:, 0, 3] = -3.5
        P2[:, 2, 3] = z[::-1]
        P = np.concatenate([P, P2])
    return P


def test_path_queries():
    p = RoadPath(_straight())
    assert p.s[0] == -160.0 and p.s[-1] >= 199.0 + 160.0  # extended beyond both ends
    k = p.index(50.0)
    np.testing.assert_allclose(p.p[k, [0, 2]], [0.0, 50.0], atol=1e-9)
    assert p.p[k, 1] == pytest.approx(CAMERA_HEIGHT, abs=0.011)  # the road 1.65 m below (bias < 1 cm)
    np.testing.assert_allclose(p.r[k], [1, 0, 0], atol=1e-9)  # right of travel is +x
    pts = np.array([[1.0, 1.65, 50.3], [-2.9, 1.65, 50.0], [3.5, 1.65, 50.0]])
    assert p.in_band(pts, left=3.0, right=2.0).tolist() == [True, True, False]
    assert not p.in_band(pts, 3.0, 2.0, dirs=np.array([0, 0, 1.0]), mode="crossing").any()  # all parallel
    assert p.in_band(pts, 3.0, 2.0, dirs=np.array([1.0, 0, 0]), mode="crossing").tolist() == [True, True, False]
    q = RoadPath(_straight(back=True))
    rev = q.revisits(0, len(q), reach=8.0)
    s_turn = 199.0
    assert not rev[q.s < s_turn].any()  # the first pass re-drives nothing
    assert rev[(q.s > s_turn + 80) & (q.s < s_turn + 150)].all()  # the way back re-drives it


def test_the_road_lies_the_camera_height_below_the_camera_on_a_hill_and_never_less():
    """A drive climbing a 9 % grade at 1.1 m per frame: the road lies the camera's height below every camera (to
    the 1 cm ordering bias), not a sample's step of the grade lower (the camera then rode 10 cm high over the
    road, and the road-plane scale read its steps 6 % short). A car standing while its ground truth drifts up
    10 cm: the road is at least the camera's height below each of those cameras."""
    n = 150
    climb = np.tile(np.eye(4), (n, 1, 1))
    climb[:, 2, 3] = 1.1 * np.arange(n)
    climb[:, 1, 3] = -0.09 * climb[:, 2, 3]  # y down: climbing
    gap = RoadPath(climb).height_gap
    assert np.all(np.abs(gap - CAMERA_HEIGHT) < 0.011), (gap.min(), gap.max())
    drift = np.tile(np.eye(4), (n, 1, 1))
    drift[:, 2, 3] = np.concatenate([np.arange(50.0), np.full(50, 50.0), 50.0 + np.arange(1.0, 51.0)])
    drift[50:100, 1, 3] = -np.linspace(0.0, 0.1, 50)  # standing, the ground truth climbs 10 cm
    drift[100:, 1, 3] = -0.1
    gap = RoadPath(drift).height_gap
    assert gap.min() >= CAMERA_HEIGHT - 1e-9 and gap[99] == pytest.approx(CAMERA_HEIGHT + 0.1, abs=0.011)  # the highest one


def test_procedural_drive_is_kitti_like():
    P = generate_drive(1500, np.random.default_rng(3))
    np.testing.assert_allclose(P[0], np.eye(4), atol=1e-12)
    R = P[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    speed = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1) / 0.1
    assert speed.max() <= 15.5 and speed.mean() > 4.0
    acc = np.diff(speed) / 0.1
    assert np.abs(acc).max() < 4.0
    heading = np.unwrap(np.arctan2(P[:, 0, 2], P[:, 2, 2]))
    assert np.abs(np.diff(heading)).sum() > np.pi / 2  # turns
    a = procedural(50, seed=7, seq=1)
    assert a.lines == procedural(50, seed=7, seq=1).lines
    assert a.lines != procedural(50, seed=8, seq=1).lines


def test_textures_are_world_fixed_and_mipmapped(textures):
    rng = np.random.default_rng(0)
    n = 5000
    tex = rng.integers(0, textures.count, n)
    u, v = rng.uniform(0, 40, n).astype(np.float32), rng.uniform(0, 40, n).astype(np.float32)
    fp = rng.uniform(0.005, 0.5, n).astype(np.float32)
    c0, g0 = sample(textures, tex, u, v, fp)
    c1, g1 = sample(textures, tex, u + np.float32(UV_PERIOD), v - np.float32(UV_PERIOD), fp)
    np.testing.assert_allclose(c0, c1, atol=2e-3)  # the per-triangle UV wrap changes nothing
    np.testing.assert_allclose(g0, g1, atol=2e-3)
    o = textures.origin.reshape(-1, LEVELS, 2)
    for t in (0, textures.facade_ids[0]):
        x0, y0 = o[t, 0].astype(int)
        x1, y1 = o[t, 1].astype(int)
        lvl0 = textures.atlas[y0:y0 + S, x0:x0 + S]
        lvl1 = textures.atlas[y1:y1 + S // 2, x1:x1 + S // 2]
        np.testing.assert_allclose(lvl1, lvl0.reshape(S // 2, 2, S // 2, 2, 3).mean(axis=(1, 3)), atol=1e-5)
        assert np.array_equal(textures.atlas[y0 - PAD, x0:x0 + S], lvl0[-PAD])  # wrapped border
        assert lvl0.std() > 0.02  # detail to match


def test_scene_stays_bounded_on_a_kitti_length_drive(textures):
    tr = procedural(4200, seed=0, seq=9)
    path = RoadPath(tr.source_poses)
    world = World(path, [0, 9], textures)
    sizes = []
    for i in range(0, 4200, 150):
        keys = world.active(tr.poses[i, :3, 3], float(path.frame_s[i]))
        sizes.append(len(keys))
    assert max(sizes) <= 80 and min(sizes) > 5
    mesh = world.mesh(world.active(tr.poses[4000, :3, 3], float(path.frame_s[4000])))
    assert 1000 < len(mesh) < 400_000


def _turning_frames_facing_near(session: Session, near_m: float = 10.0) -> tuple[int, int]:
    """(turning frames, of those the ones facing a surface nearer than ``near_m``) of a session's drive: a
    turn is >= 1 deg/frame of yaw; the faced surface is the median exact depth of the central half of the
    left frame (tools/bench_shipped.py's hard-frames conditions)."""
    from advo.vo.skill import frame_motions

    euler, _ = frame_motions(session.traj.poses)
    turning = np.flatnonzero(np.abs(np.degrees(euler[:, 1])) >= 1.0)
    near = 0
    for i in turning:
        _, depth = session.render(int(i))
        h, w = depth.shape[1:]
        centre = depth[0, h // 4: 3 * h // 4, w // 4: 3 * w // 4]
        near += bool((centre > 0).any() and np.median(centre[centre > 0]) < near_m)
    return len(turning), near


def test_narrow_streets_face_the_corner_facades_and_keep_the_car_clear(shared_dir, tmp_path):
    """``streets="narrow"`` (old-town streets): the seed's lane width and curb, one lane each way, no parking
    lane, fronts NARROW_SETBACK behind 1.8-2.2 m sidewalks. Along validation window 40 (KITTI 00 from 1022,
    87 turning frames) the drawn world never faces a facade nearer than 10 m in a turn, the narrow one does in
    about 20 turning frames; and the car's volume stays empty along the drive."""
    from advo.pipeline.synth.world import NARROW_SETBACK

    def session(streets):
        return Session(SynthConfig(out=str(tmp_path), seq="40", trajectory=str(shared_dir / "kitti/poses/00.txt"),
                                   start=1022, frames=300, size=(96, 32), streets=streets))

    drawn, narrow = session("drawn"), session("narrow")
    a, b = drawn.world.street, narrow.world.street
    assert (b.lane_w, b.curb_h) == (a.lane_w, a.curb_h)
    assert (b.n_left, b.n_right, b.park_left, b.park_right) == (1, 0, False, False)
    assert 1.8 <= b.walk_left <= 2.2 and 1.8 <= b.walk_right <= 2.2
    setbacks = [lot["setback"] for lots in narrow.world._lots.values() for lot in lots]
    assert setbacks and NARROW_SETBACK[0] <= min(setbacks) and max(setbacks) <= NARROW_SETBACK[1]
    assert not any(narrow.world._cars.values())  # no parking lane, no parked car
    turning, near_drawn = _turning_frames_facing_near(drawn)
    _, near_narrow = _turning_frames_facing_near(narrow)
    assert turning >= 80 and near_drawn == 0 and near_narrow >= 10, (near_drawn, near_narrow)
    assert _assert_clear(narrow, range(0, 300, 20)) == 15


def test_a_street_profile_is_checked_and_an_older_render_is_the_drawn_one(tmp_path, capsys):
    from advo.pipeline.cli import main as cli
    from advo.pipeline.synth import validate
    from advo.depth.errors import InputError

    with pytest.raises(InputError, match="--streets 'wide': expected one of drawn, narrow"):
        validate(SynthConfig(procedural=True, streets="wide"))
    root = tmp_path / "w"
    base = ["synth", "--out", str(root), "--seq", "00", "--procedural", "--size", "64x32", "--frames", "2"]
    assert cli(base) == 0
    saved = root / "sequences" / "00" / "synth_config.yaml"
    text = saved.read_text()
    assert "streets: drawn" in text
    saved.write_text("".join(line + "\n" for line in text.splitlines() if not line.startswith("streets:")))
    assert cli(base) == 0  # rendered before the setting existed: the drawn streets, the same settings
    capsys.readouterr()
    assert cli([*base, "--streets", "narrow"]) == 2
    assert "streets 'drawn' -> 'narrow'" in capsys.readouterr().err


def test_sun_shadows_fall_where_a_panel_hides_the_sun(textures):
    """A floor 1.65 m under the camera and a panel 4 m above the camera over x in [-1, 1], z in [10, 12],
    with the sun overhead: floor points under the panel get only the sky's light (the render with the
    sun off), every other floor point is lit exactly as without shadows."""
    from dataclasses import replace

    from advo.pipeline.synth.render import Renderer, draw_lighting

    rig = make_rig("odometry", (160, 64))
    light = replace(draw_lighting(np.random.default_rng(0)), sun_dir=np.array([0.0, -1.0, 0.0], np.float32))
    b = MeshBuilder()
    _quad(b, -50, 50, CAMERA_HEIGHT, CAMERA_HEIGHT, 0.5, 60.0)
    _quad(b, -1.0, 1.0, -4.0, -4.0, 10.0, 12.0)  # out of view (above the top image row)
    mesh = b.build()
    renders = {}
    for name, shadows, lt in (("shadow", True, light), ("plain", False, light),
                              ("no sun", False, replace(light, sun=np.zeros(3, np.float32)))):
        r = Renderer(rig, textures, lt, lines=(), shadows=shadows)
        r.set_mesh(mesh)
        renders[name] = r.render(np.eye(4))
    depth = renders["plain"][1][0]
    np.testing.assert_array_equal(renders["shadow"][1][0], depth)
    K = rig.K
    v, u = np.mgrid[0:64, 0:160]
    floor = depth > 0
    z = np.where(floor, depth, 1.0)
    x = (u - K[0, 2]) / K[0, 0] * z - rig.tx[2]  # camera 2 sits at x = -tx[2] in camera 0
    under = floor & (np.abs(x) < 0.95) & (z > 10.05) & (z < 11.95)
    clear = floor & ~((np.abs(x) < 1.05) & (z > 9.95) & (z < 12.05))
    assert under.sum() > 20 and not (renders["plain"][1][0][:5] > 0).any()  # the panel itself is not in view
    shadow, plain, dark = (renders[k][0][0].astype(int) for k in ("shadow", "plain", "no sun"))
    np.testing.assert_array_equal(shadow[clear], plain[clear])
    assert np.abs(shadow[under] - dark[under]).max() <= 1  # float rounding of light - sun vs. light without sun
    assert (plain[under].mean(axis=1) > dark[under].mean(axis=1) + 10).all()  # the sun mattered there
