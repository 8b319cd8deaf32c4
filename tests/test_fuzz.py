"""CI smoke of the libFuzzer targets (tests/fuzz/, `make fuzz` runs 1,000,000 executions each):
the core line parser and the upload decoder, built with clang -fsanitize=fuzzer,address,undefined
from tests/fuzz/fuzz.mk, each fuzzed for a short while from the seed corpus. Any crash, sanitizer
report, leak or hang fails."""
from __future__ import annotations

import re
import shutil
import subprocess

import pytest
from conftest import REPO

SMOKE_S = 20                 # per target: CI's smoke of docs/link.md, both well under a minute
TARGETS = ("line", "upload")


@pytest.fixture(scope="module")
def fuzzers(tmp_path_factory):
    if not shutil.which("clang"):
        pytest.fail("clang is required for the fuzz targets (apt-get install clang libclang-rt-14-dev)")
    out = tmp_path_factory.mktemp("fuzz")
    proc = subprocess.run(["make", "--no-print-directory", f"BUILD={out}",
                           "fuzz-build"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


@pytest.mark.parametrize("target", TARGETS)
def test_fuzz_smoke(fuzzers, target, tmp_path):
    exe = fuzzers / "fuzz" / f"fuzz_{target}"
    seeds = REPO / "tests" / "fuzz" / "corpus" / target
    assert len(list(seeds.iterdir())) >= 5, "seed corpus"
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    proc = subprocess.run([str(exe), f"-max_total_time={SMOKE_S}", "-timeout=5", "-max_len=1024",
                           f"-artifact_prefix={tmp_path}/", "-print_final_stats=1", str(corpus), str(seeds)],
                          capture_output=True, text=True, timeout=SMOKE_S + 120,
                          env={"UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"})
    log = proc.stderr
    runs = int(re.search(r"stat::number_of_executed_units: (\d+)", log).group(1))
    print(f"\nfuzz_{target}: {runs} executions in {SMOKE_S} s")
    assert proc.returncode == 0, log[-3000:]
    assert "runtime error" not in log and "ERROR: AddressSanitizer" not in log, log[-3000:]
    assert not list(tmp_path.glob("crash-*")) and not list(tmp_path.glob("timeout-*"))
    assert runs > 10_000
    # Every seed was read and run first (then mutated from).
    n_seeds = len(list(seeds.iterdir()))
    assert re.search(rf"^INFO:\s+{n_seeds} files found in {re.escape(str(seeds))}$", log, re.M), log[:2000]
