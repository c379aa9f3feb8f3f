"""The machine description written beside every measurement (vhmpc_jax.io.machine)."""

from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.io.machine import cpu_summary, describe

ZEN4 = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx avx2 fma avx512f avx512dq

processor\t: 1
vendor_id\t: AuthenticAMD
cpu family\t: 23
model\t\t: 49
model name\t: AMD EPYC 7B12
flags\t\t: fpu sse2 avx avx2 fma
"""


def test_the_first_processor_is_described_with_family_model_and_vector_unit():
    assert cpu_summary(ZEN4) == "AMD EPYC (family 25, model 17, AVX-512)"
    # the same vendor line on an AVX2 machine reads differently
    zen3 = ZEN4.replace("model\t\t: 17", "model\t\t: 1").replace(" avx512f avx512dq", "")
    assert cpu_summary(zen3) == "AMD EPYC (family 25, model 1, AVX2)"


def test_missing_fields_are_left_out_and_no_model_name_gives_none():
    assert cpu_summary("processor\t: 0\nmodel name\t: Some CPU\n") == "Some CPU"
    assert cpu_summary("processor\t: 0\nflags\t: avx2\n") is None
    assert cpu_summary("") is None


@settings(max_examples=50, deadline=None)
@given(
    family=st.integers(0, 255),
    model=st.integers(0, 255),
    flags=st.sets(st.sampled_from(["sse2", "avx", "avx2", "fma", "avx512f", "avx512bw"])),
)
def test_the_widest_vector_unit_is_named(family, model, flags):
    text = (
        f"processor : 0\ncpu family : {family}\nmodel : {model}\nmodel name : X\nflags : {' '.join(flags)}\n"
    )
    got = cpu_summary(text)
    widest = (
        "AVX-512"
        if "avx512f" in flags
        else "AVX2"
        if "avx2" in flags
        else "SSE2"
        if "sse2" in flags
        else None
    )
    want = ", ".join(p for p in (f"family {family}", f"model {model}", widest) if p)
    assert got == f"X ({want})"


def test_describe_names_cores_and_python():
    text = describe()
    assert " cores, Python 3." in text
