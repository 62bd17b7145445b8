"""Tests of slam_gym.datasets: registry, data directory, integrity checks and the readers, on the real files.

Damaged copies are made in ``tmp_path`` (laid out like the data directory); the original folder is only read.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slam_gym import datasets as ds
from slam_gym.datasets import (
    DATASETS,
    DataCorruptError,
    DataNotFoundError,
    DatasetInfo,
    data_dir,
    load_mrclam,
    load_phd_synthetic,
    load_victoria_park,
    require,
)

VP_URL = DATASETS["victoria_park"].url


# ---------------------------------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------------------------------


def _snapshot(root: Path, name: str) -> dict[str, tuple[int, int]]:
    info = DATASETS[name]
    return {f: (info.file_in(root, f).stat().st_size, info.file_in(root, f).stat().st_mtime_ns) for f in info.files}


@pytest.fixture
def copy_dataset(data_dir, tmp_path):
    """Copy one data set's files into ``tmp_path`` laid out like the data directory; returns (root, folder).

    On teardown, checks that the original files were left as they were.
    """
    before: dict[str, dict] = {}

    def make(name: str) -> tuple[Path, Path]:
        info = DATASETS[name]
        before[name] = _snapshot(data_dir, name)
        root = tmp_path / "data"
        for f in info.files:
            dst = info.file_in(root, f)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(info.file_in(data_dir, f), dst)
        return root, info.folder_in(root)

    yield make
    for name, snap in before.items():
        assert _snapshot(data_dir, name) == snap, f"the original {name} files were modified"


def _replace_line(file: Path, lineno: int, text: str) -> None:
    lines = file.read_text().splitlines(keepends=True)
    lines[lineno - 1] = text + "\n"
    file.write_text("".join(lines))


def _keep_lines(file: Path, n: int) -> None:
    lines = file.read_text().splitlines(keepends=True)
    file.write_text("".join(lines[:n]))


# ---------------------------------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------------------------------


def test_registry_names():
    assert set(DATASETS) == {"phd_synthetic", "victoria_park", "mrclam7"}
    for name, info in DATASETS.items():
        assert info.name == name
        assert info.url.startswith(("http://", "https://"))
        assert info.citation
        assert set(info.sha256) == set(info.files)


def test_registry_digests_match_sha256sums(data_dir):
    sums = {}
    for line in (data_dir / "SHA256SUMS").read_text().splitlines():
        if line.strip():
            digest, rel = line.split(maxsplit=1)
            sums[rel.strip()] = digest
    registered = {f"{info.folder}/{f}": info.sha256[f] for info in DATASETS.values() for f in info.files}
    assert registered == sums


def test_dataset_info_is_validated():
    good = dict(name="x", folder="x", files=("a.dat",), sha256={"a.dat": "0" * 64}, url="https://e.org", citation="c")
    info = DatasetInfo(**good)
    with pytest.raises(TypeError):
        info.sha256["a.dat"] = "1" * 64  # read-only mapping
    with pytest.raises(dataclasses.FrozenInstanceError):
        info.url = "https://other.org"
    hash(info)
    for change, word in [
        (dict(sha256={"a.dat": "XYZ"}), "64 lowercase hex"),
        (dict(sha256={"b.dat": "0" * 64}), "one digest per file"),
        (dict(files=()), "at least one file"),
        (dict(folder="/abs"), "relative"),
        (dict(files=("../a.dat",), sha256={"../a.dat": "0" * 64}), "relative"),
        (dict(url="ftp://e.org"), "url"),
        (dict(rows={"zz.dat": 3}), "rows"),
    ]:
        with pytest.raises(ValueError, match=word):
            DatasetInfo(**{**good, **change})


def test_require_unknown_name(tmp_path):
    with pytest.raises(ValueError, match="registered.*mrclam7"):
        require("kitti", tmp_path)
    with pytest.raises(ValueError, match="not files of data set"):
        require("victoria_park", tmp_path, files=("laser.dat",))


# ---------------------------------------------------------------------------------------------------------------------
# Data directory
# ---------------------------------------------------------------------------------------------------------------------


def test_data_dir_without_env_or_path(monkeypatch):
    monkeypatch.delenv(ds.DATA_ENV, raising=False)
    with pytest.raises(DataNotFoundError, match="SLAM_GYM_DATA") as err:
        data_dir()
    assert isinstance(err.value, FileNotFoundError)
    assert "shared data folder" in str(err.value)
    monkeypatch.setenv(ds.DATA_ENV, "")
    with pytest.raises(DataNotFoundError, match="SLAM_GYM_DATA"):
        data_dir()
    with pytest.raises(DataNotFoundError):
        load_victoria_park()


def test_data_dir_message_names_the_arguments_each_caller_has(monkeypatch):
    # gym.make / --env-kwarg take data_dir= (path= is the scenario's trajectory there); only the loaders take path=
    monkeypatch.delenv(ds.DATA_ENV, raising=False)
    with pytest.raises(DataNotFoundError) as err:
        data_dir()
    msg = str(err.value)
    assert "data_dir=... (gym.make / --env-kwarg)" in msg and "path=... (the loaders)" in msg
    assert "pass path=... or" not in msg
    with pytest.raises(DataNotFoundError, match=r"from the data_dir / path argument"):
        data_dir("/nonexistent/slam-gym-data")


def test_data_dir_missing_folder(tmp_path, monkeypatch):
    gone = tmp_path / "nowhere"
    with pytest.raises(DataNotFoundError, match="does not exist") as err:
        data_dir(gone)
    assert str(gone) in str(err.value) and "SLAM_GYM_DATA" in str(err.value)
    monkeypatch.setenv(ds.DATA_ENV, str(gone))
    with pytest.raises(DataNotFoundError, match="SLAM_GYM_DATA="):
        data_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(DataNotFoundError, match="not a folder"):
        data_dir(tmp_path / "file")


def test_data_dir_explicit_and_env(data_dir, monkeypatch, tmp_path):
    assert ds.data_dir(data_dir) == data_dir
    assert ds.data_dir(str(data_dir)) == data_dir
    monkeypatch.setenv(ds.DATA_ENV, str(data_dir))
    assert ds.data_dir() == data_dir
    assert ds.data_dir(tmp_path) == tmp_path  # the argument wins over the variable


# ---------------------------------------------------------------------------------------------------------------------
# require and the checksum cache
# ---------------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(DATASETS))
def test_require_real_data(data_dir, name):
    folder = require(name, data_dir)
    assert folder == data_dir / DATASETS[name].folder
    for f in DATASETS[name].files:
        p = (folder / f).resolve()
        st_ = p.stat()
        assert ds._DIGEST_CACHE[(str(p), st_.st_size, st_.st_mtime_ns)] == DATASETS[name].sha256[f]


def test_require_uses_env(data_dir):
    # the autouse fixture of conftest.py points SLAM_GYM_DATA at the data directory
    assert require("victoria_park") == data_dir / "victoria_park"


def test_checksum_cache_sees_a_changed_file(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    require("victoria_park", root)
    f = folder / "gps.dat"
    data = bytearray(f.read_bytes())
    st_ = f.stat()
    data[10] = ord("9") if data[10] != ord("9") else ord("8")  # same size, different content
    f.write_bytes(bytes(data))
    os.utime(f, ns=(st_.st_atime_ns, st_.st_mtime_ns + 1_000_000_000))
    with pytest.raises(DataCorruptError, match="gps.dat"):
        require("victoria_park", root)


# ---------------------------------------------------------------------------------------------------------------------
# Readers on the real files
# ---------------------------------------------------------------------------------------------------------------------


def test_phd_synthetic(data_dir):
    w = load_phd_synthetic(data_dir)
    assert w.landmark_ids.shape == (160,) and w.landmark_ids.dtype == np.int64
    assert np.array_equal(np.sort(w.landmark_ids), np.arange(1, 161))
    assert w.landmarks.shape == (160, 2)
    assert 306 <= w.landmarks[:, 0].min() < 307 and 1198 < w.landmarks[:, 0].max() <= 1199
    assert 302 <= w.landmarks[:, 1].min() < 304 and 1167 <= w.landmarks[:, 1].max() < 1168
    assert w.controls.shape == (4000, 2)
    assert abs(w.controls[:, 0].mean() - 1.0) < 0.05
    assert np.abs(w.controls[:, 1]).max() < np.deg2rad(1.1) and np.all(w.controls[:, 1] != 0)
    np.testing.assert_allclose(w.start_pose, [300.0, 400.0, np.deg2rad(-5.0)], atol=1e-9)
    assert w.dt == 1.0
    assert not w.landmarks.flags.writeable and not w.controls.flags.writeable


def test_victoria_park(data_dir):
    v = load_victoria_park(data_dir)
    assert v.detections.shape == (52_974, 3)
    assert v.n_scans == 7_230 and v.scan_times.shape == (7_230,) and v.scan_start.shape == (7_231,)
    assert v.scan_times[0] == pytest.approx(0.852) and v.scan_times[-1] == pytest.approx(1549.241)
    assert np.all(np.diff(v.scan_times) > 0) and np.all(np.diff(v.scan_start) > 0)
    assert v.detections.shape[0] / v.n_scans == pytest.approx(7.3, abs=0.05)
    # vehicle-frame bearings: the laser's 0..pi shifted by -pi/2
    assert -np.pi / 2 < v.detections[:, 1].min() and v.detections[:, 1].max() < np.pi / 2
    assert v.detections[0, 1] == pytest.approx(0.88575 - np.pi / 2)
    assert np.all(v.detections[:, 0] > 0) and np.all(v.detections[:, 2] > 0)
    assert v.inputs.shape == (61_945, 2) and v.input_times.shape == (61_945,)
    assert np.median(np.diff(v.input_times)) == pytest.approx(0.025, abs=1e-3)  # 40 Hz
    assert v.gps.shape == (4_466, 2) and v.gps_times.shape == (4_466,)
    assert np.diff(v.gps_times).max() == pytest.approx(58.3, abs=0.1)  # longest GPS gap
    assert np.hypot(*v.gps[0]) < 5.0  # starts near the origin
    assert v.scan(0).shape == (8, 3) and v.scan(-1).shape[0] == 52_974 - v.scan_start[-2]
    with pytest.raises(IndexError):
        v.scan(7_230)
    assert dataclasses.astuple(v.vehicle) == (2.83, 0.76, 3.78, 0.50)
    assert not v.detections.flags.writeable


@pytest.fixture(scope="module")
def mrclam_robots(data_dir):
    """The five robots of MRCLAM data set 7, read once for this module."""
    return {robot: load_mrclam(robot, path=data_dir) for robot in range(1, 6)}


@pytest.mark.parametrize("robot", [1, 2, 3, 4, 5])
def test_mrclam_robot(mrclam_robots, robot):
    m = mrclam_robots[robot]
    odo, meas, gt = ds._MRCLAM_ROWS[robot]
    assert m.robot == robot and m.dataset == 7
    assert m.odometry.shape == (odo, 2) and m.odometry_times.shape == (odo,)
    assert m.meas.shape == (meas, 2) and m.meas_barcodes.shape == (meas,) and m.meas_barcodes.dtype == np.int64
    assert m.gt_poses.shape == (gt, 3) and m.gt_times.shape == (gt,)
    assert m.landmarks.shape == (15, 2) and np.array_equal(m.landmark_subjects, np.arange(6, 21))
    assert m.barcodes.shape == (20,) and np.array_equal(np.sort(m.barcode_subjects), np.arange(1, 21))
    assert len(m.barcode_to_subject) == 20 and m.barcode_to_subject[5] == 1 and m.barcode_to_subject[25] == 20
    assert np.array_equal(m.robot_subjects, np.arange(1, 6))
    assert 0.9 <= m.meas[:, 0].min() and m.meas[:, 0].max() <= 8.6
    assert np.abs(m.meas[:, 1]).max() < 0.6
    assert 880 < m.odometry_times[-1] - m.odometry_times[0] < 910  # about 900 s
    assert np.all(np.diff(m.meas_times) >= 0)
    # every detection is of a landmark, another robot, or an unknown barcode (a misread); never of itself
    kinds = m.meas_is_landmark.astype(int) + m.meas_is_robot + m.meas_is_unknown
    assert np.all(kinds == 1)
    assert not np.any(m.meas_subjects == robot)
    assert m.meas_is_landmark.mean() > 0.7


def test_mrclam_detection_mix(mrclam_robots):
    """Counts of landmark / robot / misread detections per robot, as measured on data set 7."""
    expected = {1: (2578, 650, 0), 2: (3818, 700, 0), 3: (4425, 965, 9), 4: (1822, 555, 0), 5: (3424, 1336, 0)}
    for robot, counts in expected.items():
        m = mrclam_robots[robot]
        assert (m.meas_is_landmark.sum(), m.meas_is_robot.sum(), m.meas_is_unknown.sum()) == counts
    m = mrclam_robots[3]
    assert sorted(set(m.meas_barcodes[m.meas_is_unknown].tolist())) == [34, 52]


def test_mrclam_landmark_truth_near_detections(mrclam_robots):
    """A landmark detection lies near where its barcode's landmark is seen from the Vicon pose (median < 0.2 m)."""
    m = mrclam_robots[1]
    sel = np.flatnonzero(m.meas_is_landmark)
    k = np.clip(np.searchsorted(m.gt_times, m.meas_times[sel]), 0, len(m.gt_times) - 1)
    pose = m.gt_poses[k]
    r, b = m.meas[sel, 0], m.meas[sel, 1]
    seen = pose[:, :2] + r[:, None] * np.stack([np.cos(pose[:, 2] + b), np.sin(pose[:, 2] + b)], axis=1)
    idx = np.searchsorted(m.landmark_subjects, m.meas_subjects[sel])
    err = np.linalg.norm(seen - m.landmarks[idx], axis=1)
    assert np.median(err) < 0.2


@pytest.mark.parametrize("robot", [0, 6, -1, 1.0, True, "1"])
def test_mrclam_bad_robot(data_dir, robot):
    with pytest.raises(ValueError, match=r"1\.\.5"):
        load_mrclam(robot, path=data_dir)


@pytest.mark.parametrize("dataset", [0, 10, 7.0, True, "7", [7]])
def test_mrclam_dataset_number_out_of_range(data_dir, dataset):
    with pytest.raises(ValueError, match=r"MRCLAM data set must be an integer in 1\.\.9"):
        load_mrclam(1, dataset=dataset, path=data_dir)


def _mrclam_copy_under(number: int, data_dir: Path, root: Path, robot: int = 1) -> Path:
    """Data set 7's files of one robot (and the shared tables) laid out as MRCLAM data set ``number``."""
    folder = root / "mrclam" / f"MRCLAM_Dataset{number}"
    folder.mkdir(parents=True)
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat",
                 *(f"Robot{robot}_{kind}.dat" for kind in ("Groundtruth", "Measurement", "Odometry"))):
        shutil.copyfile(DATASETS["mrclam7"].file_in(data_dir, name), folder / name)
    return folder


def test_mrclam_other_dataset_loads_by_number_only_with_the_unpinned_opt_in(data_dir, tmp_path):
    """A data set other than 7 in the standard layout loads by number; its files have no pinned digests, so only
    with allow_unpinned (a clear error without it, naming the opt-in), and the env's metrics record it."""
    root = tmp_path / "data"
    _mrclam_copy_under(3, data_dir, root)
    with pytest.raises(ValueError, match=r"'mrclam3' has no pinned digests .*allow_unpinned=True"):
        load_mrclam(1, dataset=3, path=root)
    with pytest.raises(ValueError, match="allow_unpinned=True"):
        gym.make("SlamGym/Mrclam-v0", dataset=3, robot=1, data_dir=root)
    three = load_mrclam(1, dataset=3, path=root, allow_unpinned=True)
    seven = load_mrclam(1, path=data_dir)
    assert three.dataset == 3 and seven.dataset == 7
    np.testing.assert_array_equal(three.meas, seven.meas)
    np.testing.assert_array_equal(three.gt_poses, seven.gt_poses)
    with pytest.raises(DataNotFoundError, match="Robot2_Odometry.dat"):  # only robot 1's files were laid out
        load_mrclam(2, dataset=3, path=root, allow_unpinned=True)
    env = gym.make("SlamGym/Mrclam-v0", dataset=3, robot=1, data_dir=root, allow_unpinned=True, episode_steps=20)
    env.reset(seed=0)
    assert env.unwrapped.episode_metrics()["data_pinned"] == 0
    pinned = gym.make("SlamGym/Mrclam-v0", robot=1, data_dir=data_dir, episode_steps=20)
    pinned.reset(seed=0)
    assert pinned.unwrapped.episode_metrics()["data_pinned"] == 1
    # the opt-in changes nothing for the pinned data set: it is verified all the same
    assert load_mrclam(1, path=data_dir, allow_unpinned=True).meas.shape == seven.meas.shape


def test_the_real_data_evaluation_takes_the_mrclam_data_set_by_number(data_dir, tmp_path):
    """``slam-gym reproduce real-data mrclam3 --allow-unpinned``: data set 7's files under number 3 are played and
    their rows say so (data_pinned = 0); without the opt-in the run stops with the error that names it."""
    from slam_gym import reproduce

    root = tmp_path / "data"
    _mrclam_copy_under(3, data_dir, root)
    with pytest.raises(ValueError, match="allow_unpinned=True"):
        reproduce.run("reproduce", "real-data", tmp_path / "refused", quick=True, datasets=["mrclam3"],
                      agents=["nn"], episode_steps=10, data_dir=str(root))
    out = reproduce.run("reproduce", "real-data", tmp_path / "out", quick=True, datasets=["mrclam3"], agents=["nn"],
                        episode_steps=10, data_dir=str(root), allow_unpinned=True)
    rows = [r for r in out["rows"] if r["agent"] == "nn"]
    assert [(r["dataset"], r["robot"], r["steps"], r["data_pinned"]) for r in rows] == [("mrclam3", 1, 10, 0)]
    assert not rows[0]["error"]
    assert (tmp_path / "out" / "mrclam3_paths.png").is_file()


def test_mrclam_checks_only_its_files(copy_dataset):
    root, folder = copy_dataset("mrclam7")
    (folder / "Robot5_Odometry.dat").unlink()
    assert load_mrclam(1, path=root).robot == 1
    with pytest.raises(DataNotFoundError, match="Robot5_Odometry.dat"):
        load_mrclam(5, path=root)
    with pytest.raises(DataNotFoundError, match="Robot5_Odometry.dat"):
        require("mrclam7", root)


# ---------------------------------------------------------------------------------------------------------------------
# Damaged copies
# ---------------------------------------------------------------------------------------------------------------------


def test_missing_files(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    (folder / "inputs.dat").unlink()
    (folder / "gps.dat").unlink()
    with pytest.raises(DataNotFoundError) as err:
        load_victoria_park(root)
    msg = str(err.value)
    assert "inputs.dat" in msg and "gps.dat" in msg and "measurements.dat" not in msg
    assert str(folder / "inputs.dat") in msg and str(folder / "gps.dat") in msg
    assert VP_URL in msg and "2 missing" in msg


def test_missing_dataset_folder(tmp_path):
    with pytest.raises(DataNotFoundError, match="Environment_SLAM.mat") as err:
        load_phd_synthetic(tmp_path)
    assert DATASETS["phd_synthetic"].url in str(err.value)
    assert str(tmp_path / "phd_synthetic" / "Environment_SLAM.mat") in str(err.value)


def test_wrong_checksum(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    f = folder / "measurements.dat"
    with open(f, "a") as fh:
        fh.write("  1549.300   10.00000    1.00000    0.20000\n")  # a well-formed extra row
    actual = hashlib.sha256(f.read_bytes()).hexdigest()
    with pytest.raises(DataCorruptError) as err:
        load_victoria_park(root)
    msg = str(err.value)
    assert "measurements.dat" in msg and "inputs.dat" not in msg
    assert DATASETS["victoria_park"].sha256["measurements.dat"] in msg and actual in msg
    assert "Re-download" in msg and VP_URL in msg
    # verify=False exists only on the loaders (gym.make and the CLI cannot pass it): the message says so
    assert "slam_gym.datasets.load_victoria_park(..., verify=False)" in msg and "the envs always verify" in msg
    assert "(or pass verify=False" not in msg
    assert load_victoria_park(root, verify=False).detections.shape == (52_975, 3)  # readable without the check


def test_truncated_file_at_line_boundary(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    _keep_lines(folder / "inputs.dat", 30_000)
    with pytest.raises(DataCorruptError, match="inputs.dat.*SHA-256"):
        load_victoria_park(root)
    with pytest.raises(DataCorruptError, match=r"inputs\.dat: truncated: 30000 data rows, expected 61945"):
        load_victoria_park(root, verify=False)


def test_truncated_file_mid_line(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    f = folder / "measurements.dat"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2 + 15])  # cut inside a row
    n_lines = f.read_text().count("\n") + 1
    match = rf"measurements\.dat: malformed row, line {n_lines}: expected 4 columns"
    with pytest.raises(DataCorruptError, match=match):
        load_victoria_park(root, verify=False)


def test_empty_file(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    (folder / "gps.dat").write_text("")
    with pytest.raises(DataCorruptError, match=r"gps\.dat: no data rows"):
        load_victoria_park(root, verify=False)


@pytest.mark.parametrize(
    "row, what",
    [
        ("     0.852   20.46202    abc    0.35404", r"line 100, column 3: 'abc' is not a number"),
        ("     0.852   20.46202    0.88575", r"line 100: expected 4 columns, got 3"),
        ("     0.852   20.46202    0.88575    0.35404    7.0", r"line 100: expected 4 columns, got 5"),
        ("     0.852   20.46202    nan    0.35404", r"line 100, column 3: 'nan' is not a finite number"),
    ],
)
def test_bad_row(copy_dataset, row, what):
    root, folder = copy_dataset("victoria_park")
    _replace_line(folder / "measurements.dat", 100, row)
    with pytest.raises(DataCorruptError, match="measurements.dat.*SHA-256"):
        load_victoria_park(root)
    with pytest.raises(DataCorruptError, match=r"measurements\.dat: malformed row, " + what):
        load_victoria_park(root, verify=False)


def test_time_going_backwards(copy_dataset):
    root, folder = copy_dataset("victoria_park")
    _replace_line(folder / "gps.dat", 50, "     0.500     -2.023     -1.923")
    with pytest.raises(DataCorruptError, match=r"gps\.dat: line 50: time 0\.5 \[s\] is earlier"):
        load_victoria_park(root, verify=False)


def test_mrclam_bad_rows_count_header_lines(copy_dataset):
    root, folder = copy_dataset("mrclam7")
    f = folder / "Robot2_Measurement.dat"
    _replace_line(f, 5, "1248446191.119 \t  3x2 \t  1.247 \t -0.068")  # the first data line, after 4 '#' lines
    with pytest.raises(DataCorruptError, match=r"Robot2_Measurement\.dat: malformed row, line 5, column 2: '3x2'"):
        load_mrclam(2, path=root, verify=False)
    _replace_line(f, 5, "1248446191.119 \t  32.5 \t  1.247 \t -0.068")
    with pytest.raises(DataCorruptError, match=r"Robot2_Measurement\.dat: line 5: the barcode number must be an int"):
        load_mrclam(2, path=root, verify=False)
    assert load_mrclam(1, path=root).robot == 1  # the other robots' files are untouched and still verify


def test_mrclam_truncated_barcodes(copy_dataset):
    root, folder = copy_dataset("mrclam7")
    _keep_lines(folder / "Barcodes.dat", 4 + 12)
    with pytest.raises(DataCorruptError, match=r"Barcodes\.dat: truncated: 12 data rows, expected 20"):
        load_mrclam(1, path=root, verify=False)
    _keep_lines(folder / "Barcodes.dat", 4)  # header only
    with pytest.raises(DataCorruptError, match=r"Barcodes\.dat: no data rows"):
        load_mrclam(1, path=root, verify=False)


def test_phd_truncated_mat(copy_dataset):
    root, folder = copy_dataset("phd_synthetic")
    f = folder / "Environment_SLAM.mat"
    f.write_bytes(f.read_bytes()[:5_000])
    with pytest.raises(DataCorruptError, match="Environment_SLAM.mat.*SHA-256"):
        load_phd_synthetic(root)
    with pytest.raises(DataCorruptError, match=r"Environment_SLAM\.mat: .*(truncated|missing)"):
        load_phd_synthetic(root, verify=False)


def test_phd_missing_variable(copy_dataset):
    import scipy.io

    root, folder = copy_dataset("phd_synthetic")
    f = folder / "Environment_SLAM.mat"
    mat = {k: v for k, v in scipy.io.loadmat(f).items() if not k.startswith("__") and k != "Robot_Control"}
    scipy.io.savemat(f, mat)
    with pytest.raises(DataCorruptError, match=r"Environment_SLAM\.mat: variable 'Robot_Control' is missing"):
        load_phd_synthetic(root, verify=False)


def test_phd_wrong_start_pose(copy_dataset):
    import scipy.io

    root, folder = copy_dataset("phd_synthetic")
    f = folder / "Environment_SLAM.mat"
    mat = {k: v for k, v in scipy.io.loadmat(f).items() if not k.startswith("__")}
    mat["Robot_Groundtruth"] = mat["Robot_Groundtruth"].copy()
    mat["Robot_Groundtruth"][2, 0] = 0.0
    scipy.io.savemat(f, mat)
    with pytest.raises(DataCorruptError, match="start pose"):
        load_phd_synthetic(root, verify=False)


# ---------------------------------------------------------------------------------------------------------------------
# The table reader on generated tables (no data needed)
# ---------------------------------------------------------------------------------------------------------------------

_finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(
    table=st.integers(1, 4).flatmap(
        lambda c: st.lists(st.lists(_finite, min_size=c, max_size=c), min_size=1, max_size=20)
    ),
    header=st.integers(0, 3),
    bad=st.data(),
)
def test_read_table_round_trip_and_bad_line(tmp_path_factory, table, header, bad):
    ncols = len(table[0])
    lines = ["# header"] * header + ["  ".join(repr(x) for x in row) for row in table]
    f = tmp_path_factory.mktemp("t") / "t.dat"
    f.write_text("\n".join(lines) + "\n")
    np.testing.assert_array_equal(ds._read_table(f, ncols, len(table)), np.array(table, dtype=float))
    with pytest.raises(DataCorruptError, match="truncated"):
        ds._read_table(f, ncols, len(table) + 1)
    row = bad.draw(st.integers(0, len(table) - 1))
    broken = list(lines)
    broken[header + row] = broken[header + row] + " oops" if bad.draw(st.booleans()) else "x" * 3
    f.write_text("\n".join(broken) + "\n")
    with pytest.raises(DataCorruptError, match=rf"t\.dat: malformed row, line {header + row + 1}\b"):
        ds._read_table(f, ncols)


def test_dataclasses_validate_shapes():
    with pytest.raises(ValueError, match=r"PhdSyntheticWorld\.landmarks must have shape \(\*, 2\)"):
        ds.PhdSyntheticWorld(np.arange(3), np.zeros((3, 3)), np.zeros((5, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="same length"):
        ds.PhdSyntheticWorld(np.arange(3), np.zeros((4, 2)), np.zeros((5, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="scan_start"):
        ds.VictoriaPark(
            scan_times=np.zeros(2), scan_start=np.array([0, 1, 5]), detections=np.zeros((4, 3)),
            input_times=np.zeros(1), inputs=np.zeros((1, 2)), gps_times=np.zeros(1), gps=np.zeros((1, 2)),
        )
    with pytest.raises(ValueError, match="wheelbase"):
        ds.VictoriaParkVehicle(wheelbase=0.0)


def test_mrclam_truth_shorter_than_the_log_is_reported(data_dir, tmp_path):
    """Vicon cut at t0 + 400 s: the images after it are dropped with a warning, and counted in the reset info and
    the episode metrics (the counts checked against the files)."""
    from slam_gym.recorded import TruthCoverageWarning

    root = tmp_path / "data"
    folder = _mrclam_copy_under(4, data_dir, root)
    gt = folder / "Robot1_Groundtruth.dat"
    lines = gt.read_text().splitlines(keepends=True)
    header = [ln for ln in lines if ln.startswith("#")]
    rows = [ln for ln in lines if not ln.startswith("#")]
    t0 = float(rows[0].split()[0])
    kept = [ln for ln in rows if float(ln.split()[0]) <= t0 + 400.0]
    gt.write_text("".join(header + kept))
    t_end = float(kept[-1].split()[0])
    whole = load_mrclam(1, path=data_dir)
    from slam_gym.recorded import MRCLAM_SCENARIO as sc, in_view  # the test counts for itself

    after = in_view(whole.meas, sc.max_range, sc.half_fov) & (whole.meas_times > t_end)
    assert after.sum() > 500  # the cut drops a large part of the log
    with pytest.warns(TruthCoverageWarning, match=rf"{np.unique(whole.meas_times[after]).size} frame\(s\) with "
                                                    rf"{after.sum()} detection\(s\)"):
        env = gym.make("SlamGym/Mrclam-v0", dataset=4, robot=1, data_dir=root, allow_unpinned=True)
    _, info = env.reset(seed=0)
    assert info["truth_dropped_detections"] == after.sum()
    assert info["truth_dropped_frames"] == np.unique(whole.meas_times[after]).size
    metrics = env.unwrapped.episode_metrics()
    assert metrics["truth_dropped_detections"] == after.sum() and metrics["truth_dropped_frames"] > 0
