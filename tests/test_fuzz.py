"""CI smoke of the libFuzzer targets (tests/fuzz/, `make fuzz` runs 1,000,000 executions each):
the core line parser and the upload decoder, built with clang -fsanitize=fuzzer,address,undefined
from tests/fuzz/fuzz.mk, each fuzzed SMOKE_RUNS times from the seed corpus (a count, not a time:
as many inputs on a busy machine as on an idle one). Any crash, sanitizer report, leak or hang
fails."""
from __future__ import annotations

import re
import shutil
import subprocess

import pytest
from conftest import REPO

# Per target: CI's smoke of docs/link.md, a tenth of `make fuzz`. A core runs about 30,000 line
# and 16,000 upload inputs a second (3.3 and 6.3 s of CPU here); the 20 s this smoke ran before
# were 3-6 x as many on an idle core, fewer when the suite's other worker shared it. Fresh
# inputs each run (no fixed seed).
SMOKE_RUNS = 100_000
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
    proc = subprocess.run([str(exe), f"-runs={SMOKE_RUNS}", "-timeout=5", "-max_len=1024",
                           f"-artifact_prefix={tmp_path}/", "-print_final_stats=1", str(corpus), str(seeds)],
                          capture_output=True, text=True, timeout=300,
                          env={"UBSAN_OPTIONS": "halt_on_error=1:print_stacktrace=1"})
    log = proc.stderr
    runs = int(re.search(r"stat::number_of_executed_units: (\d+)", log).group(1))
    print(f"\nfuzz_{target}: {runs} executions")
    assert proc.returncode == 0, log[-3000:]
    assert "runtime error" not in log and "ERROR: AddressSanitizer" not in log, log[-3000:]
    assert not list(tmp_path.glob("crash-*")) and not list(tmp_path.glob("timeout-*"))
    assert runs >= SMOKE_RUNS
    # Every seed was read and run first (then mutated from).
    n_seeds = len(list(seeds.iterdir()))
    assert re.search(rf"^INFO:\s+{n_seeds} files found in {re.escape(str(seeds))}$", log, re.M), log[:2000]
