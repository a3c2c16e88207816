"""The reaching-trajectory dataset: IK success, validity under an independent dense check, files, CLI."""

import json
import shutil

import numpy as np
import pytest
from conftest import cli_in_process

from armfleet.data import load_dataset
from armfleet.errors import FileFormatError
from armfleet.planning import TrajectoryConfig, check_path, collision_model
from armfleet.planning.collision import OK
from armfleet.robots import PLATFORMS


def test_ik_success_per_platform(small_dataset):
    ds = small_dataset
    platforms = np.array([r.platform for r in ds.robots])
    for p in PLATFORMS:
        assert (ds.ik_error[platforms == p] <= 1e-3).mean() >= 0.99, p
    assert ds.trajectories.shape == (40, 100, 14, 7)
    assert ds.valid.mean() > 0.97


def test_valid_trajectories_pass_an_independent_dense_check(small_dataset):
    """Re-check every valid trajectory's 14 commands (home first) in float64 with a finer dense sampling."""
    ds = small_dataset
    cfg = TrajectoryConfig(dense=4)
    dt = cfg.duration / cfg.steps
    for r, robot in enumerate(ds.robots):
        args = (robot.kin_params(), collision_model(robot), robot.lower, robot.upper, robot.velocity, cfg)
        for n in np.flatnonzero(ds.valid[r]):
            path = np.concatenate([robot.home[None], ds.trajectories[r, n]])
            assert check_path(path, *args) == OK, (robot.name, n)
            assert np.all(np.abs(np.diff(path, axis=0)) / dt <= robot.velocity + 1e-9)
        ends = robot.fk(ds.trajectories[r, :, -1])
        np.testing.assert_allclose(ends, ds.end_positions[r])
        err = np.linalg.norm(ends[ds.valid[r]] - ds.targets[None][0][ds.valid[r]], axis=-1)
        assert err.max() <= 1e-3


def test_targets_are_shared_and_trajectories_consistent(small_dataset):
    """Consistency (Sec. IV-C): the same target index ends at the same place on every robot where valid."""
    ds = small_dataset
    both = ds.valid[0] & ds.valid[-1]
    assert both.sum() > 50
    np.testing.assert_allclose(ds.end_positions[0, both], ds.end_positions[-1, both], atol=2e-3)


def test_dataset_roundtrip_and_corruption(small_dataset, tmp_path):
    ds = small_dataset
    ds.save(tmp_path / "ds")
    back = load_dataset(tmp_path / "ds")
    for name in ("targets", "trajectories", "end_positions", "valid", "reason", "planner", "ik_error"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ds, name))
        assert getattr(back, name).dtype == getattr(ds, name).dtype
    assert [r.name for r in back.robots] == [r.name for r in ds.robots]
    assert back.manifest["config"]["seed"] == 3
    assert not list(tmp_path.glob(".ds.*")), "temporary directory left behind"

    bad = tmp_path / "bad"
    shutil.copytree(tmp_path / "ds", bad)
    (bad / "arrays.npz").write_bytes(b"garbage")
    with pytest.raises(FileFormatError, match="corrupt"):
        load_dataset(bad)
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    manifest["format_version"] = 99
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FileFormatError, match="regenerate"):
        load_dataset(bad)
    with pytest.raises(FileFormatError, match="not a directory"):
        load_dataset(tmp_path / "nothing")


def test_cli_generate_and_its_errors(tmp_path):
    out = tmp_path / "cli"
    # in this process (the CLI's generate runs through the installed script in conftest.trained_model)
    run = cli_in_process("generate", "--out", out, "--platforms", "yumi,panda", "--per-platform", "2", "--targets",
                         "10", "--seed", "4", "--planar")
    assert run.returncode == 0, run.stderr
    assert "yumi" in run.stdout and "panda" in run.stdout and "IK success" in run.stdout
    ds = load_dataset(out)
    assert ds.trajectories.shape == (4, 10, 14, 7)
    assert np.ptp(ds.targets[:, 2]) == 0  # planar variant
    bad = cli_in_process("generate", "--out", tmp_path / "x", "--platforms", "yumi,kuka")
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1].startswith("error: unknown platform 'kuka'")
    assert "Traceback" not in bad.stderr and not (tmp_path / "x").exists()
