"""`armfleet meta-train` killed mid-run resumes from its last saved state, bit-identical to an uninterrupted run."""

import subprocess

from conftest import ARMFLEET, cli_in_process, sigkill_when


def test_meta_train_resumes_after_sigkill(trained_model, tmp_path):
    d = trained_model
    # the shared model's training config at 100 epochs: its compiled step program, loaded from the cache
    args = ["meta-train", "--method", "ours", "--data", d / "data", "--vae", d / "vae", "--epochs", "100",
            "--meta-batch", "8", "--learning-rate", "1e-3", "--end-weight", "0", "--save-every", "20"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen([ARMFLEET, *map(str, args), "--out", str(killed)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    assert sigkill_when(proc, killed / "resume" / "config.json"), "no training state was saved"
    assert not (killed / "params.safetensors").exists(), "the training finished before it could be killed"
    resumed = cli_in_process(*args, "--out", killed)  # the rerun, in this process (the killed run was the script)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "resumed from epoch" in resumed.stderr
    assert not (killed / "resume").exists()
    whole = tmp_path / "whole"  # the uninterrupted reference, in this process (the same programs and flags)
    assert cli_in_process(*args, "--out", whole).returncode == 0
    assert (killed / "params.safetensors").read_bytes() == (whole / "params.safetensors").read_bytes()
    assert (killed / "metrics.jsonl").read_text() == (whole / "metrics.jsonl").read_text()
    # a finished model is not trained again without --overwrite, and another training's state is not resumed
    again = cli_in_process(*args, "--out", killed)
    assert again.returncode == 2 and "pass --overwrite" in again.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed", "whole"]
