"""A one-line description of the machine a measurement was made on."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_summary(cpuinfo: str) -> str | None:
    """The first processor of a /proc/cpuinfo text as "model name (family F, model M,
    VECTOR)", VECTOR the widest of AVX-512 (avx512f), AVX2 and SSE2 in its flags; None
    without a model name. Virtual machines often report only a vendor's line ("AMD EPYC"),
    so the family, model and vector unit tell two such machines apart."""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        key = key.strip()
        if not sep:
            if fields:  # the blank line after the first processor
                break
            continue
        fields.setdefault(key, value.strip())
    if "model name" not in fields:
        return None
    flags = set(fields.get("flags", "").split())
    units = (("avx512f", "AVX-512"), ("avx2", "AVX2"), ("sse2", "SSE2"))
    vector = next((name for flag, name in units if flag in flags), None)
    details = [f"family {fields['cpu family']}" if "cpu family" in fields else None]
    details += [f"model {fields['model']}" if "model" in fields else None, vector]
    details = [d for d in details if d]
    return fields["model name"] + (f" ({', '.join(details)})" if details else "")


def describe() -> str:
    """CPU (:func:`cpu_summary`), core count and Python version, e.g. for benchmark and
    report files."""
    cpu = platform.processor() or platform.machine()
    try:
        cpu = cpu_summary(Path("/proc/cpuinfo").read_text()) or cpu
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"
