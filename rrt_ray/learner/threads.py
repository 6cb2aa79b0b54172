"""numpy's BLAS at one thread wherever collectors and evaluators run Q forwards (threadpoolctl).

OpenBLAS threads a [16, 256] @ [256, 256] product; on a shared 2-core machine the threads wait on
each other and rollout_batch 16 ran slower than 1 (issue 10). `blas_pinned()` limits only the BLAS
libraries numpy (and scipy) loaded, for the duration of a `with` block: torch's intra-op threads
(its own OpenMP pool) are left as configured, so a learner in the same process keeps them.
`pin_blas_for_process()` is the same limit for a whole process (an explorer actor's).
"""

from __future__ import annotations

import importlib
import sys

from threadpoolctl import ThreadpoolController

_controller: ThreadpoolController | None = None
_modules_seen = 0
_process_limit = None


def _load_numba_blas() -> None:
    """numba's kernels call scipy's BLAS (scipy.linalg.cython_blas), which their first call loads: loaded with this
    module, before any limit, so a limit entered before that call covers it too (~0.35 s, paid by numba anyway)."""
    try:
        importlib.import_module("scipy.linalg.cython_blas")
    except ImportError:  # no scipy: numba has no BLAS of its own to load either
        pass


_load_numba_blas()


def _get() -> ThreadpoolController:
    """The BLAS libraries loaded so far. Discovery is ~0.1 ms, entering a limit then ~10 us, so it is
    redone only after new imports: one may load another BLAS."""
    global _controller, _modules_seen
    if _controller is None or len(sys.modules) != _modules_seen:
        _controller = ThreadpoolController()
        _modules_seen = len(sys.modules)
    return _controller


def blas_pinned(threads: int = 1):
    """Context manager: numpy's BLAS at `threads` threads inside the block, restored after it."""
    return _get().limit(limits=threads, user_api="blas")


def pin_blas_for_process(threads: int = 1) -> None:
    """BLAS at `threads` threads for the rest of this process (kept alive here, never restored)."""
    global _process_limit
    _process_limit = _get().limit(limits=threads, user_api="blas")


def blas_threads() -> list[int]:
    """Current thread counts of the BLAS libraries loaded in this process (for tests and benchmarks)."""
    return [lib.num_threads for lib in ThreadpoolController().select(user_api="blas").lib_controllers]
