"""Description of the machine a benchmark ran on (for results files)."""
from __future__ import annotations

import datetime
import os
import platform
import subprocess


_SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")


def _cpu_id(cpuinfo: str) -> dict:
  """Model name, vendor, family/model/stepping and the SIMD extensions of the first CPU in
  /proc/cpuinfo.

  The model name alone ("AMD EPYC") hides which generation a VM got; XLA's CPU code differs
  with the vector extensions, so both speed and float rounding (hence the exact curves) can
  differ between VMs that print the same model name.
  """
  fields = {}
  for line in cpuinfo.splitlines():
    if not line.strip():
      break                                   # first processor only
    key, _, value = line.partition(":")
    fields[key.strip()] = value.strip()
  flags = set(fields.get("flags", "").split())
  return dict(
      cpu=fields.get("model name") or platform.processor() or "unknown",
      cpu_vendor=fields.get("vendor_id"),
      cpu_family_model_stepping="/".join(
          fields.get(k, "?") for k in ("cpu family", "model", "stepping")),
      cpu_simd=[f for f in _SIMD_FLAGS if f in flags])


def _cpu_id_here() -> dict:
  try:
    with open("/proc/cpuinfo") as f:
      return _cpu_id(f.read())
  except OSError:
    return dict(cpu=platform.processor() or "unknown", cpu_vendor=None,
                cpu_family_model_stepping=None, cpu_simd=None)


def _memory_gib() -> float | None:
  try:
    with open("/proc/meminfo") as f:
      for line in f:
        if line.startswith("MemTotal:"):
          return round(int(line.split()[1]) / 2 ** 20, 1)
  except OSError:
    pass
  return None


def _git(*args: str) -> str | None:
  try:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
    return out.stdout.strip() if out.returncode == 0 else None
  except (OSError, subprocess.SubprocessError):
    return None


def describe() -> dict:
  """CPU (model, family/model/stepping, SIMD), cores, memory, jax/jaxlib versions, backend,
  devices, date and git commit."""
  import jax
  import jaxlib
  dirty = _git("status", "--porcelain", "--untracked-files=no")
  try:
    usable = len(os.sched_getaffinity(0))
  except AttributeError:
    usable = os.cpu_count()
  return dict(
      **_cpu_id_here(),
      cpu_count=os.cpu_count(),
      cpu_usable=usable,
      memory_gib=_memory_gib(),
      platform=platform.platform(),
      python=platform.python_version(),
      jax=jax.__version__,
      jaxlib=jaxlib.__version__,
      backend=jax.default_backend(),
      devices=[str(d) for d in jax.devices()],
      date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
      git_commit=_git("rev-parse", "HEAD"),
      git_dirty=bool(dirty) if dirty is not None else None,
  )


def markdown(info: dict) -> str:
  return "\n".join(f"- **{k}**: {v}" for k, v in info.items())
