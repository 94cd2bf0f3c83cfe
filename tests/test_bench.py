"""The benchmarks' JSON says which CPU produced it: figures differ several-fold between CPU types."""
from pivot_r.bench import cpu_description

CPUINFO = """processor\t: 0
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse2 avx avx2 fma
processor\t: 1
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse2 avx avx2 fma
"""


def test_the_cpu_is_named_with_its_widest_vector_unit():
    assert cpu_description(CPUINFO).startswith("AMD EPYC 7B13 (avx2), ")
    amx = CPUINFO.replace("avx2 fma", "avx2 avx512f amx_bf16")
    assert cpu_description(amx).startswith("AMD EPYC 7B13 (amx_bf16), ")
    assert "(no avx2)" in cpu_description("model name : Old CPU\nflags : sse2\n")
