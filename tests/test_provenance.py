"""Results say what made them: the CPU (benchmarks differ several-fold between CPU types) and the libraries."""
from pivot_r.core.provenance import cpu_description, made_with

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


def test_made_with_names_the_libraries_that_decide_the_numbers():
    import mujoco
    import numpy

    m = made_with()
    assert m["numpy"] == numpy.__version__ and m["mujoco"] == mujoco.__version__ and " cores" in m["machine"]
