"""Where a run's numbers come from: the code revision and the numeric platform it trained on.

Bit identity is a same-platform promise: the same code and seed give the same rows only where the CPU
takes the same kernel paths (torch's CPU capability, the BLAS/oneDNN build, the thread count).
``numeric_platform()`` records what decides that; ``platform_differences`` says which of it differs.
"""
from __future__ import annotations

import functools
import os
import platform as _platform
import subprocess
from pathlib import Path

#: Environment variables that force other kernel paths (recorded when set; the thread count is recorded
#: as torch uses it, so OMP_NUM_THREADS and the like are not among them).
KERNEL_VARIABLES = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS",
                    "OPENBLAS_CORETYPE")
#: The platform fields on which bit identity depends (the rest is context: python, os).
NUMERIC_KEYS = ("machine", "cpu_vendor", "cpu_model", "cpu_capability", "torch", "numpy", "blas", "onednn",
                "threads", "device", "kernel_variables")


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def git_revision() -> str | None:
    """The short commit of the checkout this package runs from (None outside a git checkout: a wheel)."""
    out = _git("rev-parse", "--short", "HEAD")
    return out.strip() or None if out else None


@functools.lru_cache(maxsize=1)
def git_dirty() -> bool | None:
    """Whether that checkout has uncommitted changes to tracked files outside docs/ (None outside a
    checkout): a report being rebuilt rewrites committed pages there, which changes no result."""
    if git_revision() is None:
        return None
    out = _git("status", "--porcelain", "--untracked-files=no", "--", ":(top)", ":(top,exclude)docs")
    return None if out is None else bool(out.strip())


def version_text() -> str:
    """``ebtl 0.1.0 (git abc1234, dirty)``; a wheel install shows the version alone."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        v = version("ebtl")
    except PackageNotFoundError:
        v = "unknown"
    rev = git_revision()
    if rev is None:
        return f"ebtl {v}"
    return f"ebtl {v} (git {rev}{', dirty' if git_dirty() else ''})"


@functools.lru_cache(maxsize=1)
def _cpu() -> tuple[str | None, str | None]:
    """(vendor, model name) from /proc/cpuinfo, else what the platform module says."""
    vendor = model = None
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "vendor_id" and vendor is None:
                vendor = value.strip()
            elif key == "model name" and model is None:
                model = value.strip()
            if vendor and model:
                break
    except OSError:
        pass
    return vendor, model or _platform.processor() or None


@functools.lru_cache(maxsize=1)
def _torch_build() -> tuple[str | None, str | None]:
    """(BLAS, oneDNN) as torch's build reports them, e.g. ('mkl 2024.2', 'v3.7.1')."""
    import torch
    blas = onednn = None
    for line in torch.__config__.show().splitlines():
        text = line.strip()
        if "Math Kernel Library Version" in text:
            blas = "mkl " + text.split("Version", 1)[1].split()[0].split("-")[0]
        elif text.startswith("- Intel(R) MKL-DNN") or text.startswith("- oneDNN"):
            onednn = next((w for w in text.split() if w.startswith("v") and w[1:2].isdigit()), text)
        elif blas is None and "BLAS_INFO=" in text:
            blas = text.split("BLAS_INFO=", 1)[1].split(",")[0]
    return blas, onednn


def numeric_platform(device: str = "cpu") -> dict:
    """What this process computes on, now (call it after the run set its thread count)."""
    import numpy
    import torch
    vendor, model = _cpu()
    blas, onednn = _torch_build()
    out = {
        "machine": _platform.machine(),
        "cpu_vendor": vendor,
        "cpu_model": model,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "blas": blas,
        "onednn": onednn,
        "threads": torch.get_num_threads(),
        "device": str(device),
        "kernel_variables": {k: os.environ[k] for k in KERNEL_VARIABLES if k in os.environ},
        "python": _platform.python_version(),
        "os": f"{_platform.system()} {_platform.release()}",
    }
    if str(device).startswith("cuda") and torch.cuda.is_available():
        out["cuda_device"] = torch.cuda.get_device_name(torch.device(device))
        out["cuda"] = torch.version.cuda
    return out


def platform_differences(a: dict, b: dict) -> list[str]:
    """The numeric fields in which two platforms differ, as ``key: a -> b`` (empty: bit identity expected)."""
    keys = list(NUMERIC_KEYS) + sorted(k for k in ("cuda_device", "cuda") if k in a or k in b)
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys if a.get(k) != b.get(k)]


def platform_summary(p: dict) -> str:
    """One line: ``Intel(R) Xeon(R) ... (GenuineIntel), AVX512 kernels, 1 thread, torch 2.13.0, numpy 2.4.6, mkl 2024.2``."""
    threads = p.get("threads")
    forced = ", ".join(f"{k}={v}" for k, v in (p.get("kernel_variables") or {}).items())
    parts = [f"{p.get('cpu_model')} ({p.get('cpu_vendor')}, {p.get('machine')})",
             f"{p.get('cpu_capability')} kernels", f"{threads} thread{'s' if threads != 1 else ''}",
             f"torch {p.get('torch')}", f"numpy {p.get('numpy')}", f"blas {p.get('blas')}"]
    if p.get("cuda_device"):
        parts.append(f"{p['cuda_device']} (cuda {p.get('cuda')})")
    if forced:
        parts.append(forced)
    return ", ".join(parts)
