"""`advo synth` from outside: KITTI layouts, loaders, calibration, exact stereo/temporal geometry,
determinism and bad input. Tiny images (128x48) and a few frames keep it fast."""
from __future__ import annotations

import filecmp
from pathlib import Path

import cv2
import numpy as np
import pytest

from advo.depth.errors import InputError
from advo.pipeline.synth import SynthConfig, main
from advo.pipeline.synth.calib import ODOMETRY_P, ODOMETRY_SIZE, ODOMETRY_TR, RAW_CAM, RAW_SIZE, make_rig

SIZE = (128, 48)
POSES_08 = "kitti/poses/08.txt"


@pytest.fixture(scope="module")
def kitti_root(tmp_path_factory, shared_dir) -> Path:
    """Frames 1000-1005 of KITTI 08 (a street with buildings both sides)."""
    root = tmp_path_factory.mktemp("synth_kitti")
    main(SynthConfig(out=str(root), seq="08", trajectory=str(shared_dir / POSES_08), start=1000, frames=6,
                     size=SIZE, workers=1))
    return root


@pytest.fixture(scope="module")
def proc_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_proc")
    main(SynthConfig(out=str(root), seq="3", procedural=True, start=40, frames=6, size=SIZE, seed=1, workers=1))
    return root


def _read(path: Path, depth: bool = False) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img.astype(np.float32) / 256.0 if depth else img[..., ::-1].astype(np.float32)


def _parse_calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, vals = line.partition(":")
        try:
            out[key.strip()] = np.array([float(v) for v in vals.split()])
        except ValueError:
            out[key.strip()] = vals.strip()
    return out


# --------------------------------------------------------------------------------------- calibration
def test_embedded_templates_are_kittis_real_calibration(shared_dir):
    real = _parse_calib(shared_dir / "kitti/real/sequences/00/calib.txt")
    for c in range(4):
        np.testing.assert_array_equal(np.array(ODOMETRY_P[c]), real[f"P{c}"])
    np.testing.assert_array_equal(np.array(ODOMETRY_TR), real["Tr"])
    raw = _parse_calib(shared_dir / "kitti/raw_calib/2011_09_26/calib_cam_to_cam.txt")
    for c in range(4):
        for key in ("K", "D", "R", "T", "R_rect", "P_rect", "S"):
            name = f"{key}_0{c}" if key not in ("R_rect", "P_rect") else f"{key}_0{c}"
            np.testing.assert_array_equal(np.array(RAW_CAM[c][key]), raw[name], err_msg=name)
        np.testing.assert_array_equal(raw[f"S_rect_0{c}"], RAW_SIZE)


@pytest.mark.parametrize("layout", ["odometry", "raw"])
def test_calib_scaling(layout):
    W0, H0 = ODOMETRY_SIZE if layout == "odometry" else RAW_SIZE
    templ = {c: np.array(ODOMETRY_P[c] if layout == "odometry" else RAW_CAM[c]["P_rect"]).reshape(3, 4) for c in range(4)}
    for W, H in [(640, 192), (128, 48), (W0, H0)]:
        rig = make_rig(layout, (W, H))
        K0 = templ[0][:, :3]
        want = np.diag([W / W0, H / H0, 1.0]) @ K0
        np.testing.assert_allclose(rig.K, want, rtol=1e-6)  # rounded to the file's print format
        for c in range(4):
            tx = templ[c][0, 3] / templ[c][0, 0]  # KITTI's rectified offset reading (pykitti, devkit)
            np.testing.assert_allclose(rig.tx[c], tx, rtol=1e-6, atol=1e-9)
            np.testing.assert_array_equal(rig.P[c][1:, 3], [0.0, 0.0])  # exactly rectified
            np.testing.assert_allclose(rig.P[c][:, :3], rig.K, rtol=0, atol=0)
        assert 0.53 < rig.baseline() < 0.535  # KITTI's colour baseline, about 0.54 m
        assert rig.fx / W == pytest.approx(K0[0, 0] / W0, rel=1e-6)  # fx/W survives the resize


def test_written_calib_scales_back_to_kitti(kitti_root):
    from advo.pipeline.data.kitti import open_sequence

    seq = open_sequence(kitti_root, "08")
    rig = make_rig("odometry", SIZE)
    np.testing.assert_array_equal(seq.calib.K(2), rig.K)
    assert seq.calib.baseline() == pytest.approx(rig.baseline(), abs=1e-12)
    full = seq.calib.scaled(*ODOMETRY_SIZE)
    # The synthetic camera is defined at its size by plain scaling (no image is resized); Calib.scaled is an
    # image resize (depth.rig: pixel centres kept), so going back to 1241x376 gives KITTI's fx exactly and
    # its principal point moved by the half-pixel term (W0/W - 1) / 2 (was: compared with plain scaling).
    K0 = np.array(ODOMETRY_P[2]).reshape(3, 4)[:, :3]
    shift = [0.5 * (ODOMETRY_SIZE[0] / SIZE[0] - 1), 0.5 * (ODOMETRY_SIZE[1] / SIZE[1] - 1)]
    np.testing.assert_allclose(full.K(2), K0 + [[0, 0, shift[0]], [0, 0, shift[1]], [0, 0, 0]], rtol=1e-6)
    tr = _parse_calib(kitti_root / "sequences/08/calib.txt")["Tr"]
    np.testing.assert_array_equal(tr, ODOMETRY_TR)


# ---------------------------------------------------------------------------------------- the layout
def test_odometry_layout_and_contract(kitti_root, shared_dir):
    seq = kitti_root / "sequences" / "08"
    for folder in ("image_2", "image_3", "depth_2", "depth_3"):
        names = sorted(p.name for p in (seq / folder).iterdir())
        assert names == [f"{i:06d}.png" for i in range(6)], folder
    img = cv2.imread(str(seq / "image_2/000000.png"), cv2.IMREAD_UNCHANGED)
    dep = cv2.imread(str(seq / "depth_2/000000.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (48, 128, 3) and img.dtype == np.uint8
    assert dep.shape == (48, 128) and dep.dtype == np.uint16
    assert (dep == 0).any() and (dep > 0).mean() > 0.5  # sky has no depth, most pixels do
    src = [line.strip() for line in (shared_dir / POSES_08).read_text().splitlines() if line.strip()]
    assert (kitti_root / "poses/08.txt").read_text().splitlines() == src[1000:1006]  # verbatim rows
    times = (seq / "times.txt").read_text().splitlines()
    assert times[:2] == ["0.000000e+00", "1.000000e-01"] and len(times) == 6
    calib = _parse_calib(seq / "calib.txt")
    assert sorted(calib) == ["P0", "P1", "P2", "P3", "Tr"]
    import yaml

    conf = yaml.safe_load((seq / "synth_config.yaml").read_text())
    assert conf["frames"] == 6 and conf["start"] == 1000 and conf["size"] == list(SIZE)


def test_loaders_read_the_output(kitti_root):
    import pykitti

    from advo.pipeline.data.kitti import open_sequence
    from advo.vo.pose_io import read_kitti_poses

    ds = pykitti.odometry(str(kitti_root), "08")
    assert len(ds) == 6 and ds.get_cam2(0).size == SIZE and ds.get_cam3(5).size == SIZE
    rig = make_rig("odometry", SIZE)
    np.testing.assert_allclose(ds.calib.K_cam2, rig.K)
    assert ds.calib.b_rgb == pytest.approx(rig.baseline(), rel=1e-6)  # via Tr, printed to 13 digits
    gt = read_kitti_poses(kitti_root / "poses/08.txt")
    np.testing.assert_allclose(np.array(ds.poses), gt)

    seq = open_sequence(kitti_root, "08")
    assert len(seq) == 6 and seq.has_camera(2) and seq.has_camera(3)
    np.testing.assert_array_equal(seq.image(2, cam=3), _read(seq.image_path(2, cam=3)).astype(np.uint8))
    d = seq.depth(4, cam=2)
    np.testing.assert_array_equal(d, _read(kitti_root / "sequences/08/depth_2/000004.png", depth=True))
    np.testing.assert_allclose(seq.poses, gt)
    np.testing.assert_allclose(seq.timestamps, np.arange(6) * 0.1)


def test_raw_layout_reads_as_kitti_raw(tmp_path):
    import pykitti

    from advo.pipeline.data.kitti import open_sequence
    from advo.vo.pose_io import read_kitti_poses

    main(SynthConfig(out=str(tmp_path), seq="7", procedural=True, frames=4, size=(96, 32), seed=2, layout="raw", workers=1))
    drive = tmp_path / "2011_09_26" / "2011_09_26_drive_0007_sync"
    assert sorted(p.name for p in (drive / "image_02/data").iterdir()) == [f"{i:010d}.png" for i in range(4)]
    assert len(list((drive / "depth_03/data").iterdir())) == 4
    ds = pykitti.raw(str(tmp_path), "2011_09_26", "0007")
    assert len(ds) == 4 and ds.get_cam2(3).size == (96, 32)
    rig = make_rig("raw", (96, 32))
    assert ds.calib.b_rgb == pytest.approx(rig.baseline(), rel=1e-6)
    gt = read_kitti_poses(drive / "synth_poses.txt")
    gt = np.linalg.inv(gt[0]) @ gt
    T_cam0_imu = ds.calib.T_cam0_imu
    from_oxts = np.array([o.T_w_imu for o in ds.oxts]) @ np.linalg.inv(T_cam0_imu)
    np.testing.assert_allclose(np.linalg.inv(from_oxts[0]) @ from_oxts, gt, atol=1e-6)  # OXTS round trip
    seq = open_sequence(drive)
    assert len(seq) == 4 and seq.depth(0, cam=3) is not None
    np.testing.assert_allclose(seq.poses, gt, atol=1e-6)
    # A drive of another size would need another day calibration: refused, nothing touched.
    before = (tmp_path / "2011_09_26/calib_cam_to_cam.txt").read_text()
    with pytest.raises(InputError, match="calib_cam_to_cam.txt"):
        main(SynthConfig(out=str(tmp_path), seq="8", procedural=True, frames=2, size=(64, 32), layout="raw", workers=1))
    assert (tmp_path / "2011_09_26/calib_cam_to_cam.txt").read_text() == before
    assert not (tmp_path / "2011_09_26/2011_09_26_drive_0008_sync").exists()


def test_slice_and_rebase(shared_dir):
    from advo.pipeline.synth.trajectory import from_kitti_file

    path = shared_dir / POSES_08
    rows = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    tr = from_kitti_file(path, start=100, frames=3)
    assert list(tr.lines) == rows[100:103]
    reb = from_kitti_file(path, start=100, frames=3, rebase=True)
    P = np.array([[float(v) for v in line.split()] + [0, 0, 0, 1] for line in reb.lines]).reshape(3, 4, 4)
    np.testing.assert_allclose(P[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(P, np.linalg.inv(tr.poses[0]) @ tr.poses, atol=1e-11)
    np.testing.assert_array_equal(reb.poses, tr.poses)  # the world and the images are the same


# ------------------------------------------------------------------------------ exact geometry of it
def _stereo_mae(root: Path, seq: str, i: int) -> tuple[float, float, float]:
    """Warp image_3 into image_2 with disparity fx*B/depth_2: (MAE warped, MAE unwarped, valid share)."""
    from advo.pipeline.data.kitti import open_sequence

    s = open_sequence(root, seq)
    I2, I3 = s.image(i, 2).astype(np.float32), s.image(i, 3).astype(np.float32)
    D2, D3 = s.depth(i, 2), s.depth(i, 3)
    fx, B = s.calib.K(2)[0, 0], s.calib.baseline()
    H, W = D2.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float32), np.arange(H, dtype=np.float32))
    disp = np.where(D2 > 0, fx * B / np.maximum(D2, 1e-6), 0).astype(np.float32)
    mx = u - disp
    warped = cv2.remap(I3, mx, v, cv2.INTER_LINEAR)
    seen = cv2.remap(D3, mx, v, cv2.INTER_NEAREST)  # occluded in camera 3: another depth there
    valid = (D2 > 0) & (mx >= 0) & (mx <= W - 1) & (np.abs(seen - D2) < 0.02 * D2 + 0.05)
    return float(np.abs(warped - I2)[valid].mean()), float(np.abs(I3 - I2)[valid].mean()), float(valid.mean())


def _temporal_mae(root: Path, seq: str, i: int) -> tuple[float, float, float]:
    """Warp frame i+1 into frame i (camera 2) through depth_2 of frame i and the pose change."""
    from advo.pipeline.data.kitti import open_sequence

    s = open_sequence(root, seq)
    K = s.calib.K(2)
    T2 = s.calib.T_cam_cam0(2)
    Tw0, Tw1 = s.poses[i] @ np.linalg.inv(T2), s.poses[i + 1] @ np.linalg.inv(T2)
    T10 = np.linalg.inv(Tw1) @ Tw0
    I0, I1 = s.image(i, 2).astype(np.float32), s.image(i + 1, 2).astype(np.float32)
    D0, D1 = s.depth(i, 2), s.depth(i + 1, 2)
    H, W = D0.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    X = np.stack([(u - K[0, 2]) / K[0, 0] * D0, (v - K[1, 2]) / K[1, 1] * D0, D0, np.ones_like(D0)], -1) @ T10.T
    z = np.maximum(X[..., 2], 1e-6)
    pu = (K[0, 0] * X[..., 0] / z + K[0, 2]).astype(np.float32)
    pv = (K[1, 1] * X[..., 1] / z + K[1, 2]).astype(np.float32)
    warped = cv2.remap(I1, pu, pv, cv2.INTER_LINEAR)
    seen = cv2.remap(D1, pu, pv, cv2.INTER_NEAREST)
    valid = (D0 > 0) & (pu >= 0) & (pu <= W - 1) & (pv >= 0) & (pv <= H - 1) & (np.abs(seen - z) < 0.02 * z + 0.05)
    return float(np.abs(warped - I0)[valid].mean()), float(np.abs(I1 - I0)[valid].mean()), float(valid.mean())


@pytest.mark.parametrize("which", ["kitti", "proc"])
def test_stereo_warp_reproduces_image_2(which, kitti_root, proc_root):
    root, seq = (kitti_root, "08") if which == "kitti" else (proc_root, "03")
    for i in (0, 5):
        warped, unwarped, valid = _stereo_mae(root, seq, i)
        assert valid > 0.5
        assert unwarped > 3.0  # the views really differ (textured world, 0.53 m apart)
        assert warped < 0.2 * unwarped, (i, warped, unwarped)  # about 0.13 here


@pytest.mark.parametrize("which", ["kitti", "proc"])
def test_temporal_warp_reproduces_next_frame(which, kitti_root, proc_root):
    root, seq = (kitti_root, "08") if which == "kitti" else (proc_root, "03")
    for i in (0, 4):
        warped, unwarped, valid = _temporal_mae(root, seq, i)
        assert valid > 0.3
        # what remains is resampling at edges (one ray per pixel at 128x48); 0.1 of it at 640x192
        assert warped < 0.35 * unwarped, (i, warped, unwarped)


# -------------------------------------------------------------------------------- determinism, input
def _tree(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def test_deterministic_across_runs_and_workers(tmp_path):
    """Same arguments -> byte-identical files, with one process or two (frames split in blocks)."""
    confs = [SynthConfig(out=str(tmp_path / name), seq="5", procedural=True, frames=16, size=(64, 32), seed=4, workers=w)
             for name, w in (("a", 1), ("b", 2))]
    for c in confs:
        main(c)
    a, b = tmp_path / "a", tmp_path / "b"
    assert _tree(a) == _tree(b)
    for rel in _tree(a):
        if rel.name == "synth_config.yaml":
            continue  # records out and workers
        assert filecmp.cmp(a / rel, b / rel, shallow=False), rel
    main(confs[0])  # a rerun over existing output is identical too
    for rel in _tree(a):
        if rel.suffix == ".png":
            assert filecmp.cmp(a / rel, b / rel, shallow=False), rel


def test_overwrite_with_fewer_frames_removes_stale_frames(tmp_path):
    main(SynthConfig(out=str(tmp_path), seq="1", procedural=True, frames=4, size=(32, 16), workers=1))
    main(SynthConfig(out=str(tmp_path), seq="1", procedural=True, frames=2, size=(32, 16), workers=1, overwrite=True))
    assert sorted(p.name for p in (tmp_path / "sequences/01/image_2").iterdir()) == ["000000.png", "000001.png"]
    assert len((tmp_path / "poses/01.txt").read_text().splitlines()) == 2


def _cli(argv, capsys) -> tuple[int, str]:
    from advo.pipeline.cli import main as cli

    try:
        rc = cli(argv)
    except SystemExit as exc:  # usage errors exit from the parser
        rc = exc.code
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--trajectory", "{missing}"], "no such trajectory file"),
    (["--trajectory", "{bad}"], "bad.txt:2: 11 values, expected 12"),
    (["--trajectory", "{text}"], "is not a number"),
    (["--trajectory", "{short}", "--frames", "5"], "has 3 poses; --start 0 --frames 5 needs 5"),
    (["--trajectory", "{short}", "--start", "3"], "has 3 poses; --start 3 leaves no frame"),
    (["--procedural", "--size", "640x"], "--size '640x': expected WIDTHxHEIGHT"),
    (["--procedural", "--size", "0x10"], "--size '0x10': width and height must be >= 1"),
    (["--procedural", "--frames", "0"], "--frames 0"),
    ([], "exactly one of --trajectory FILE or --procedural"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, extra, message, shared_dir):
    rows = (shared_dir / POSES_08).read_text().splitlines()[:3]
    (tmp_path / "bad.txt").write_text(rows[0] + "\n" + " ".join(rows[1].split()[:11]) + "\n")
    (tmp_path / "text.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 zero\n")
    (tmp_path / "short.txt").write_text("\n".join(rows) + "\n")
    files = {"missing": tmp_path / "nope.txt", "bad": tmp_path / "bad.txt", "text": tmp_path / "text.txt",
             "short": tmp_path / "short.txt"}
    out = tmp_path / "out"
    argv = ["synth", "--out", str(out), "--seq", "00"] + [a.format(**files) for a in extra]
    rc, err = _cli(argv, capsys)
    assert rc == 2
    # a bad --size is a usage error of the subcommand (`advo synth: error: ...`), the rest input errors
    assert err.startswith(("advo: error: ", "advo synth: error: ")) and err.count("\n") == 1, err
    assert message in err
    assert not out.exists()


def test_a_sequence_rendered_with_other_settings_is_not_replaced_silently(tmp_path, capsys):
    from advo.pipeline.cli import main as cli

    root = tmp_path / "w"
    base = ["synth", "--out", str(root), "--seq", "00", "--procedural", "--size", "64x32", "--seed", "1"]
    assert cli([*base, "--frames", "4"]) == 0
    frames = root / "sequences" / "00" / "image_2"
    before = {p.name: p.read_bytes() for p in frames.iterdir()}
    assert cli([*base, "--frames", "4", "--workers", "1"]) == 0  # same output settings: allowed, same bytes
    assert {p.name: p.read_bytes() for p in frames.iterdir()} == before
    capsys.readouterr()
    assert cli([*base, "--frames", "3"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "synth_config.yaml" in err and "frames 4 -> 3" in err and "--overwrite" in err
    assert {p.name: p.read_bytes() for p in frames.iterdir()} == before
    assert cli([*base, "--frames", "3", "--overwrite"]) == 0
    assert sorted(p.name for p in frames.iterdir()) == ["000000.png", "000001.png", "000002.png"]
    real = tmp_path / "real" / "sequences" / "00" / "image_2"
    real.mkdir(parents=True)
    (real / "000000.png").write_bytes(b"a real frame")
    assert cli(["synth", "--out", str(tmp_path / "real"), "--seq", "00", "--procedural", "--frames", "2", "--size", "64x32"]) == 2
    assert "did not write" in capsys.readouterr().err and (real / "000000.png").read_bytes() == b"a real frame"
