"""Training through torchrun: two CPU processes (gloo) run DistributedDataParallel end to end."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_torchrun_two_processes_train_and_write_one_checkpoint(tmp_path: Path) -> None:
    out_dir = tmp_path / "ddp"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "maskgrasp.train", "--config", "configs/smoke.toml",
        "train.steps=4", "segmentation.steps=2", "train.log_every=2", f"run.out_dir={out_dir}",
        f"data.pool_dir={tmp_path / 'pools'}",
    ]  # fmt: skip
    completed = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert completed.returncode == 0, completed.stderr[-3000:]
    records = [json.loads(line) for line in (out_dir / "metrics.jsonl").read_text().splitlines()]
    # Only rank 0 logs and saves: one record per logged step, not one per process.
    grasp_steps = [record["step"] for record in records if record["stage"] == "grasp"]
    assert grasp_steps == [2, 4]
    assert (out_dir / "model.pt").is_file() and (out_dir / "segmentation_last.pt").is_file()
