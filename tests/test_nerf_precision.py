"""Field precision: ``auto`` picks bfloat16 only on a CPU with native bfloat16 instructions, read
from ``/proc/cpuinfo``; an explicit bfloat16 that the CPU would emulate is refused by name."""

from __future__ import annotations

import pytest

from latitude_edge.nerf import precision
from latitude_edge.nerf.precision import cpu_flags, lists_native_bfloat16, require_native, resolve_precision

# Excerpts of /proc/cpuinfo: an AVX2-only AMD EPYC (this project's machine in session 14), an
# AVX-512 BF16 EPYC, a Sapphire Rapids Xeon (AMX) and a Jetson Orin's Cortex-A78AE (no bf16).
AVX2_EPYC = "processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse4_2 avx fma avx2 sha_ni\n"
BF16_EPYC = "processor\t: 0\nflags\t\t: avx2 avx512f avx512_bf16 avx512_vnni\n"
AMX_XEON = "processor\t: 0\nflags\t\t: avx2 avx512f amx_bf16 amx_tile amx_int8\n"
ORIN = "processor\t: 0\nFeatures\t: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp asimddp\n"
NEOVERSE_V1 = "processor\t: 0\nFeatures\t: fp asimd sve asimdhp bf16 i8mm svebf16\n"


@pytest.mark.parametrize("text, native", [(AVX2_EPYC, False), (BF16_EPYC, True), (AMX_XEON, True),
                                          (ORIN, False), (NEOVERSE_V1, True), ("", False)])
def test_native_bfloat16_is_read_from_the_cpu_flags(text, native):
    assert lists_native_bfloat16(text) is native


def test_cpu_flags_reads_only_flag_lines():
    assert cpu_flags("model name\t: bf16 machine\nflags\t: a b\nFeatures\t: c\n") == {"a", "b", "c"}


def test_native_bfloat16_reads_proc_cpuinfo_and_says_no_without_it(tmp_path, monkeypatch):
    (tmp_path / "cpuinfo").write_text(AMX_XEON)
    monkeypatch.setattr(precision, "_CPUINFO", tmp_path / "cpuinfo")
    precision.native_bfloat16.cache_clear()
    try:
        assert precision.native_bfloat16()
        monkeypatch.setattr(precision, "_CPUINFO", tmp_path / "missing")
        precision.native_bfloat16.cache_clear()
        assert not precision.native_bfloat16()
    finally:
        precision.native_bfloat16.cache_clear()


def test_resolve_and_require():
    assert resolve_precision("auto", "x", native=True) == "bfloat16"
    assert resolve_precision("auto", "x", native=False) == "float32"
    assert resolve_precision("bfloat16", "x", native=False) == "bfloat16"  # resolving is not refusing
    assert require_native("bfloat16", "x", native=True) == "bfloat16"
    assert require_native("float32", "x", native=False) == "float32"
    with pytest.raises(ValueError, match=r"^cfg.precision: bfloat16 was asked for, but this CPU has no native bfloat16"):
        require_native("bfloat16", "cfg.precision", native=False)
    with pytest.raises(ValueError, match=r"^cfg.precision: expected one of float32, bfloat16, auto, got 'half'"):
        require_native("half", "cfg.precision", native=True)
    with pytest.raises(ValueError, match=r"precision: expected one of float32, bfloat16, got 'auto'"):
        precision.field_precision("auto")  # a render runs at a resolved precision
