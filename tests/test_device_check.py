"""The GPU check runs on CPU too (reduced budget), so that CI keeps it working."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = {
    "cuda_tests": {"skipped", "files"},
    "recipes": {"sac", "mbpo", "demorl"},
    "sac_updates": {"eager_updates_per_s", "compiled_skipped", "cudagraphs_skipped"},
    "world_model_fit_step": {"fit_step_ms", "bare_step_ms", "ratio_to_bare"},
    "planner_round": {"round_seconds", "imagined_per_s", "bare_forward_per_s", "ratio_to_bare"},
    "halfcheetah_demorl": {"wall_seconds", "env_steps", "utd_ratio", "seconds_per_1000_env_steps"},
}


def test_device_check_on_cpu_writes_one_json(tmp_path):
    env = {**os.environ, "DEVICE": "cpu", "BUDGET": "ci", "OUT": str(tmp_path),
           "PY": sys.executable, "OMP_NUM_THREADS": "1"}  # fmt: skip
    proc = subprocess.run(
        ["bash", "benchmarks/device_check.sh"], cwd=ROOT, env=env, capture_output=True,
        text=True, timeout=600,
    )  # fmt: skip
    report = json.loads((tmp_path / "device_check.json").read_text())
    failed = {k: v for k, v in report.items() if isinstance(v, dict) and not v.get("ok")}
    assert proc.returncode == 0 and report["ok"], (failed, proc.stdout[-2000:], proc.stderr[-2000:])
    assert report["device"] == "cpu" and report["budget"] == "ci"
    assert {"commit", "machine", "torch", "total_seconds"} <= report.keys()
    for section, keys in SECTIONS.items():
        assert keys <= report[section].keys(), (section, sorted(report[section]))
    assert "CUDA" in report["sac_updates"]["cudagraphs_skipped"]
    for preset in ("sac", "mbpo", "demorl"):
        assert report["recipes"][preset]["env_steps"] == 120
    assert report["halfcheetah_demorl"]["env_steps"] == 60
    assert report["sac_updates"]["eager_updates_per_s"] > 0
