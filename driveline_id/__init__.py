"""drvid: driveline parameter identification and control for heavy trucks.

The method is Pettersson (1996), *Driveline Modeling and Principles for Speed
Control and Gear-Shift Control*; equation numbers in docstrings refer to it.

The Python API (:mod:`driveline_id.api`, docs/api.md) is imported on first use, so
that ``import driveline_id`` stays fast:

>>> import driveline_id as drv
>>> fit = drv.fit("data/trial1.csv")                   # doctest: +SKIP
>>> fit.parameters                                     # doctest: +SKIP

``validate`` and ``diagnose`` are also the names of modules of this package, so
they are called as ``driveline_id.api.validate`` and ``driveline_id.api.diagnose``
(or as methods of a model: ``fit.validate(...)``, ``fit.diagnose(...)``).
"""

import os as _os

__version__ = "0.1.0"

# The driveline's matrices are small, so threaded BLAS gains nothing and contends with
# the worker processes of fit-batch and diagnose: a 1200 x 22 least-squares solve took
# 42 ms with two OpenBLAS threads on a busy 2-core machine and 0.8 ms with one. Set
# before numpy is first imported; a value the user set is kept.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")


def _keep_freed_memory() -> None:
    """Let glibc's allocator keep freed memory for the next allocation.

    By default glibc maps each block above 128 kB (a threshold that grows to at most
    32 MB) afresh and returns freed memory at the heap's top above 128 kB, so every
    IPOPT iteration of a long log pays page faults for the same buffers again: a
    600 s log's fit spent an eighth of its time in the kernel; repeated in one process,
    it took 3.5-4.2 s with these settings against 4.4-4.7 s without (alternate rounds),
    with a third of the page faults and the same peak memory. Not done where the user
    set any ``MALLOC_`` variable, nor where the C library has no ``mallopt``.
    """
    if any(k.startswith("MALLOC_") for k in _os.environ):
        return
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3   # malloc.h
    mallopt(m_mmap_threshold, 32 << 20)   # glibc's largest dynamic threshold
    mallopt(m_trim_threshold, 1 << 30)
    mallopt(m_top_pad, 64 << 20)


_keep_freed_memory()

#: names of :mod:`driveline_id.api` available here, imported on first use
_API = ("fit", "read_params", "synth_speed", "synth_gearshift", "plot_fit",
        "Fit", "Model", "Validation", "Diagnosis", "Controller")


def __getattr__(name: str):
    if name == "api" or name in _API:
        import importlib

        api = importlib.import_module(".api", __name__)
        return api if name == "api" else getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), "api", *_API])
