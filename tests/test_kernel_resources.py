"""benchmarks/kernel_resources.py: one-line errors, and its reading of ptxas (a stand-in script
here: the CUDA toolkit is not installed on CI)."""

from __future__ import annotations

import stat

import pytest

from conftest import benchmark_script


def _module():
    return benchmark_script("kernel_resources")


@pytest.mark.parametrize("argv, message", [
    (["--arch", "0"], "error: argument --arch"),
    ([], "error: kernel_resources needs the CUDA toolkit's ptxas on PATH"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.setenv("PATH", str(tmp_path))  # no ptxas
    assert _module().main([str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message)
    assert not (tmp_path / "out").exists()


FAKE_PTXAS = """#!/bin/sh
# A stand-in for ptxas: the version probe's error, else a -v report; keeps the PTX it was given.
for a in "$@"; do case "$a" in *.ptx) src="$a";; esac; done
if grep -q '^.version 99.9' "$src"; then
  echo "ptxas $src, line 1; fatal   : Unsupported .version 99.9; current version is '8.7'" >&2; exit 1
fi
cp "$src" "$KEEP"
echo "ptxas info    : Compiling entry function 'k' for 'sm_90'" >&2
echo "    24 bytes stack frame, 8 bytes spill stores, 4 bytes spill loads" >&2
echo "ptxas info    : Used 77 registers, used 0 barriers, 24 bytes cumulative stack size" >&2
"""


def test_reads_registers_and_stack_and_lowers_a_newer_ptx_version(tmp_path, monkeypatch):
    pytest.importorskip("warp")
    from mjx_dlo import _warp_newton as wn

    fake = tmp_path / "ptxas"
    fake.write_text(FAKE_PTXAS)
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("KEEP", str(tmp_path / "kept.ptx"))
    module = _module()
    isa = module._ptx_isa(str(fake))
    assert isa == "8.7"
    r = module.resources(wn._zero_kernel(wn.ArrowBand(12, 9, 2)), 90, str(fake), isa, str(tmp_path / "w"))
    assert (r["registers"], r["stack_bytes"], r["spill_store_bytes"], r["spill_load_bytes"]) == (77, 24, 8, 4)
    kept = (tmp_path / "kept.ptx").read_text()
    assert ".entry" in kept and "sm_90" in kept  # Warp's PTX for the kernel reached ptxas
    if module._version(r["ptx_version_written"]) > (8, 7):
        assert r["ptx_version_assembled"] == "8.7" and "\n.version 8.7" in "\n" + kept
