"""Small C kernels for the per-edge products of Eq. 2 (optional, with a torch fallback).

The subequivariant function multiplies, for every edge, a ``3 x k`` basis by itself
(the Gram triangle, then ``sign(x) log(1 + |x|)``) and by a ``k x m`` coefficient
matrix. With ``k = m = 16`` and a contraction over 3 rows these are tens of thousands
of tiny matrices per call, where the BLAS's batched GEMM spends most of its time
outside arithmetic (issue 17: about 1-2 GFLOP/s). Five kernels keep each edge in
registers instead:

- ``gram_slog``: the upper triangle of ``B^T B``, its signed log and the slope
  ``1 / (1 + |g|)`` in one pass (no ``[E, k, k]`` product, no triangle gather);
- ``gram_slog_backward``: ``B (D + D^T)`` with ``D`` the triangle's gradient times
  the slope;
- ``basis_outer``: ``B^T G`` (``[E, 3, k] x [E, 3, m]``), the coefficients' gradient of
  ``B @ coeff``;
- ``basis_apply``: ``B @ C`` (``[E, 3, k] x [E, k, m]``), the vector output of Eq. 2;
- ``basis_grad``: ``G @ C^T`` (``[E, 3, m] x [E, k, m]``), its basis gradient. These two
  keep each edge's ``3 x m`` accumulators in registers (the inner loops are inlined with
  ``k = m = 16`` constant); measured 4x faster than MKL's batched GEMM at ``k = m = 16``
  and 20-50x at the input embedding's ``k = 6`` (issue 17, second pass);
- ``orthonormal_frame``: the guarded Gram-Schmidt frame of Eqs. 9-11 without a graph (the
  policy call), bitwise the torch ops' frame (compiled with strict IEEE arithmetic; the
  square roots and one cross product stay in torch), one pass per sample instead of about
  250 ops on ``[B, 3]`` tensors.

Besides, ``tanh`` is glibc's vector ``tanh`` (about 3x torch's CPU ``tanh``, to about one
ulp), the activation of the GraphConv layers and of the value MLPs
(``equievo.modules.activations.Tanh``).

They are compiled once with the system C compiler (``$CC``, ``cc`` or ``gcc``; ``-O3
-march=native -ffast-math``, the latter so that gcc calls glibc's vector ``log1p``;
no torch headers, about a second), cached under ``$XDG_CACHE_HOME/equievo`` (default
``~/.cache/equievo``, one file per source, flags and CPU, written atomically) and
called through ``ctypes``, which releases the GIL, so a large call is split over
``torch.get_num_threads()`` Python threads.

The kernels hold no autograd: ``equievo.modules.subequivariant`` wraps them in
autograd functions. Every entry point returns ``None`` when the kernels are
unavailable (no compiler, a failed build, ``set_enabled(False)``, the environment
variable ``EQUIEVO_NATIVE=0``) or do not apply (not a CPU tensor, a dtype other than
float32/float64, ``k > 64``); callers then run the plain torch ops, which compute the
same numbers (tested in float64, values and gradients). A missing compiler or a
failed build is logged once (warning).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import itertools
import logging
import os
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

logger = logging.getLogger(__name__)

#: Largest basis width the kernels accept (their stack buffer is ``KMAX x KMAX``).
KMAX = 64
#: Rows below which a call is not split over threads.
SPLIT_MIN_ROWS = 4096

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#define KMAX 64
#define DEFINE(T, S, ABS, LOG1P, COPYSIGN)                                                  \
/* g = sum_c b[e, c, i_t] b[e, c, j_t] over the upper triangle (i <= j, row-major);       \
   out = sign(g) log(1 + |g|); slope (if not NULL) = 1 / (1 + |g|) */                      \
void gram_slog_##S(const T* restrict b, T* restrict out, T* restrict slope, int64_t n, int64_t k) { \
  int64_t nt = k * (k + 1) / 2;                                                            \
  for (int64_t e = 0; e < n; ++e) {                                                        \
    const T* b0 = b + e * 3 * k; const T* b1 = b0 + k; const T* b2 = b1 + k;               \
    T* o = out + e * nt;                                                                   \
    for (int64_t i = 0; i < k; ++i) {                                                      \
      T x0 = b0[i], x1 = b1[i], x2 = b2[i];                                                \
      _Pragma("omp simd")                                                                  \
      for (int64_t j = i; j < k; ++j) o[j - i] = x0 * b0[j] + x1 * b1[j] + x2 * b2[j];     \
      o += k - i;                                                                          \
    }                                                                                      \
    o = out + e * nt;                                                                      \
    if (slope) {                                                                           \
      T* sl = slope + e * nt;                                                              \
      _Pragma("omp simd")                                                                  \
      for (int64_t t = 0; t < nt; ++t) {                                                   \
        T a = ABS(o[t]); sl[t] = (T)1 / ((T)1 + a); o[t] = COPYSIGN(LOG1P(a), o[t]);       \
      }                                                                                    \
    } else {                                                                               \
      _Pragma("omp simd")                                                                  \
      for (int64_t t = 0; t < nt; ++t) o[t] = COPYSIGN(LOG1P(ABS(o[t])), o[t]);            \
    }                                                                                      \
  }                                                                                        \
}                                                                                          \
/* out[e] = b[e] (D + D^T), D upper triangular holding grad * slope (diagonal twice) */    \
void gram_slog_backward_##S(const T* restrict b, const T* restrict grad, const T* restrict slope, \
                            T* restrict out, int64_t n, int64_t k) {                       \
  int64_t nt = k * (k + 1) / 2;                                                            \
  T s[KMAX * KMAX];                                                                        \
  T d[KMAX * (KMAX + 1) / 2];                                                              \
  for (int64_t e = 0; e < n; ++e) {                                                        \
    const T* ge = grad + e * nt; const T* se = slope + e * nt;                             \
    _Pragma("omp simd")                                                                    \
    for (int64_t t = 0; t < nt; ++t) d[t] = ge[t] * se[t];                                 \
    const T* de = d;                                                                       \
    for (int64_t i = 0; i < k; ++i) {                                                      \
      s[i * k + i] = de[0] + de[0];                                                        \
      for (int64_t j = i + 1; j < k; ++j) { s[i * k + j] = de[j - i]; s[j * k + i] = de[j - i]; } \
      de += k - i;                                                                         \
    }                                                                                      \
    for (int64_t c = 0; c < 3; ++c) {                                                      \
      const T* bc = b + (e * 3 + c) * k; T* oc = out + (e * 3 + c) * k;                    \
      for (int64_t j = 0; j < k; ++j) oc[j] = 0;                                           \
      for (int64_t i = 0; i < k; ++i) {                                                    \
        T x = bc[i]; const T* si = s + i * k;                                              \
        _Pragma("omp simd")                                                                \
        for (int64_t j = 0; j < k; ++j) oc[j] += x * si[j];                                \
      }                                                                                    \
    }                                                                                      \
  }                                                                                        \
}                                                                                          \
/* out[e] = b[e]^T g[e]: b [3, k], g [3, m] -> [k, m] (the coefficients' gradient of b @ c) */ \
void basis_outer_##S(const T* restrict b, const T* restrict g, T* restrict out, int64_t n, int64_t k, int64_t m) { \
  for (int64_t e = 0; e < n; ++e) {                                                        \
    const T* be = b + e * 3 * k; const T* ge = g + e * 3 * m; T* o = out + e * k * m;      \
    for (int64_t i = 0; i < k; ++i) {                                                      \
      T x0 = be[i], x1 = be[k + i], x2 = be[2 * k + i]; T* oi = o + i * m;                 \
      _Pragma("omp simd")                                                                  \
      for (int64_t j = 0; j < m; ++j) oi[j] = x0 * ge[j] + x1 * ge[m + j] + x2 * ge[2 * m + j]; \
    }                                                                                      \
  }                                                                                        \
}                                                                                          \
/* o = b @ c for one edge: b [3, k], c [k, m] -> [3, m] (inlined with constant k, m below) */ \
static inline void apply_one_##S(const T* restrict b, const T* restrict c, T* restrict o, int64_t k, int64_t m) { \
  for (int64_t j = 0; j < m; ++j) { o[j] = 0; o[m + j] = 0; o[2 * m + j] = 0; }           \
  for (int64_t i = 0; i < k; ++i) {                                                        \
    T x0 = b[i], x1 = b[k + i], x2 = b[2 * k + i]; const T* ci = c + i * m;                \
    _Pragma("omp simd")                                                                    \
    for (int64_t j = 0; j < m; ++j) { o[j] += x0 * ci[j]; o[m + j] += x1 * ci[j]; o[2 * m + j] += x2 * ci[j]; } \
  }                                                                                        \
}                                                                                          \
/* out[e] = b[e] @ c[e]: [E, 3, k] x [E, k, m] -> [E, 3, m] (the vector output of Eq. 2) */ \
void basis_apply_##S(const T* restrict b, const T* restrict c, T* restrict out, int64_t n, int64_t k, int64_t m) { \
  if (k == 16 && m == 16) {                                                                \
    for (int64_t e = 0; e < n; ++e) apply_one_##S(b + e * 48, c + e * 256, out + e * 48, 16, 16); \
  } else if (m == 16) {                                                                    \
    for (int64_t e = 0; e < n; ++e) apply_one_##S(b + e * 3 * k, c + e * k * 16, out + e * 48, k, 16); \
  } else {                                                                                 \
    for (int64_t e = 0; e < n; ++e) apply_one_##S(b + e * 3 * k, c + e * k * m, out + e * 3 * m, k, m); \
  }                                                                                        \
}                                                                                          \
/* o = g @ c^T for one edge: g [3, m], c [k, m] -> [3, k] */                               \
static inline void basis_grad_one_##S(const T* restrict g, const T* restrict c, T* restrict o, int64_t k, int64_t m) { \
  for (int64_t i = 0; i < k; ++i) {                                                        \
    const T* ci = c + i * m; T s0 = 0, s1 = 0, s2 = 0;                                     \
    _Pragma("omp simd reduction(+:s0,s1,s2)")                                              \
    for (int64_t j = 0; j < m; ++j) { s0 += g[j] * ci[j]; s1 += g[m + j] * ci[j]; s2 += g[2 * m + j] * ci[j]; } \
    o[i] = s0; o[k + i] = s1; o[2 * k + i] = s2;                                           \
  }                                                                                        \
}                                                                                          \
/* out[e] = g[e] @ c[e]^T: [E, 3, m] x [E, k, m] -> [E, 3, k] (the basis gradient of b @ c) */ \
void basis_grad_##S(const T* restrict g, const T* restrict c, T* restrict out, int64_t n, int64_t k, int64_t m) { \
  if (k == 16 && m == 16) {                                                                \
    for (int64_t e = 0; e < n; ++e) basis_grad_one_##S(g + e * 48, c + e * 256, out + e * 48, 16, 16); \
  } else if (m == 16) {                                                                    \
    for (int64_t e = 0; e < n; ++e) basis_grad_one_##S(g + e * 48, c + e * k * 16, out + e * 3 * k, k, 16); \
  } else {                                                                                 \
    for (int64_t e = 0; e < n; ++e) basis_grad_one_##S(g + e * 3 * m, c + e * k * m, out + e * 3 * k, k, m); \
  }                                                                                        \
}
DEFINE(float, f32, fabsf, log1pf, copysignf)
DEFINE(double, f64, fabs, log1p, copysign)
/* y = tanh(x) elementwise (glibc's vector tanh: about 3x torch's at about 1 ulp) */
#define DEFINE_TANH(T, S, TANH) \
void tanh_##S(const T* restrict x, T* restrict y, int64_t n) {                               \
  _Pragma("omp simd") for (int64_t i = 0; i < n; ++i) y[i] = TANH(x[i]);                   \
}
DEFINE_TANH(float, f32, tanhf)
DEFINE_TANH(double, f64, tanh)
/* The guarded Gram-Schmidt frame of equievo.modules.frames.orthonormal_frame, without a graph, in
   phases between which the caller takes the square roots and the cross product with torch (whose
   vectorised sqrt and contracted cross product differ from libm's in the last bit): each phase does
   the elementwise ops of the torch code in the same order, so the frame is bitwise the same. Strict
   IEEE arithmetic here, whatever the flags of the rest of the file (no fast-math, no contraction). */
#pragma GCC push_options
#pragma GCC optimize("no-fast-math", "fp-contract=off")
#define FRAME(T, S)                                                                          \
static inline T dot3_##S(const T* x, const T* y) { T s = x[0] * y[0]; s = s + x[1] * y[1]; return s + x[2] * y[2]; } \
static inline void horiz_##S(const T* x, const T* e3, T* o) {                               \
  T d = dot3_##S(x, e3); for (int i = 0; i < 3; ++i) o[i] = x[i] - d * e3[i];                \
}                                                                                            \
static inline void perp_##S(const T* x, const T* e3, const T* e1, T* o) {                   \
  T h[3]; horiz_##S(x, e3, h); T d = dot3_##S(h, e1); for (int i = 0; i < 3; ++i) o[i] = h[i] - d * e1[i]; \
}                                                                                            \
static inline void blend_step_##S(T* a, const T* c, T eps) {                                \
  T w = ((T)1 / (dot3_##S(a, a) + eps)) * eps; for (int i = 0; i < 3; ++i) a[i] = a[i] + w * c[i]; \
}                                                                                            \
/* phase 0: sq = |x|^2 + tiny per row (x [n, 3]) */                                          \
void frame_sqnorm_##S(const T* x, T* sq, int64_t n, T tiny) {                               \
  for (int64_t b = 0; b < n; ++b) sq[b] = dot3_##S(x + 3 * b, x + 3 * b) + tiny;            \
}                                                                                            \
/* phase 1: e3 = -g / gn; a = blend of the horizontal parts (u, then v, then fb); where; sq = |a|^2 + tiny */ \
void frame_first_##S(const T* u, const T* v, const T* g, const T* gn, const T* fb, T* e3o, T* ao, T* sq, \
                     int64_t n, int64_t k, T eps, T tiny) {                                  \
  for (int64_t b = 0; b < n; ++b) {                                                          \
    const T* gb = g + 3 * b; const T* f = fb + 3 * k * b; T* e3 = e3o + 3 * b; T* a = ao + 3 * b; T c[3], x[3]; \
    for (int i = 0; i < 3; ++i) e3[i] = -gb[i] / gn[b];                                      \
    horiz_##S(u + 3 * b, e3, a);                                                             \
    horiz_##S(v + 3 * b, e3, c); blend_step_##S(a, c, eps);                                  \
    for (int64_t j = 0; j < k; ++j) {                                                        \
      x[0] = f[j]; x[1] = f[k + j]; x[2] = f[2 * k + j]; horiz_##S(x, e3, c); blend_step_##S(a, c, eps); \
    }                                                                                        \
    if (!(dot3_##S(a, a) > tiny)) { x[0] = 1; x[1] = 0; x[2] = 0; horiz_##S(x, e3, a); }    \
    sq[b] = dot3_##S(a, a) + tiny;                                                           \
  }                                                                                          \
}                                                                                            \
/* e1 = a / |a| (the norm taken by torch) */                                                 \
void frame_e1_##S(const T* ao, const T* an, T* e1o, int64_t n) {                            \
  for (int64_t b = 0; b < n; ++b) for (int i = 0; i < 3; ++i) e1o[3 * b + i] = ao[3 * b + i] / an[b]; \
}                                                                                            \
/* phase 2: b = blend of the parts orthogonal to e3 and e1 (v, then fb), projected again; where (cr:     \
   torch's e3 x e1); sq = |b|^2 + tiny */                                                    \
void frame_second_##S(const T* v, const T* e3o, const T* e1o, const T* cr, const T* fb, T* bo, T* sq, \
                      int64_t n, int64_t k, T eps, T tiny) {                                 \
  for (int64_t b = 0; b < n; ++b) {                                                          \
    const T* e3 = e3o + 3 * b; const T* f = fb + 3 * k * b; const T* e1 = e1o + 3 * b; T* x = bo + 3 * b; \
    T a[3], c[3], y[3];                                                                      \
    perp_##S(v + 3 * b, e3, e1, a);                                                          \
    for (int64_t j = 0; j < k; ++j) {                                                        \
      y[0] = f[j]; y[1] = f[k + j]; y[2] = f[2 * k + j]; perp_##S(y, e3, e1, c); blend_step_##S(a, c, eps); \
    }                                                                                        \
    perp_##S(a, e3, e1, x);                                                                  \
    if (!(dot3_##S(x, x) > tiny)) {                                                          \
      x[0] = cr[3 * b]; x[1] = cr[3 * b + 1]; x[2] = cr[3 * b + 2];                          \
    }                                                                                        \
    sq[b] = dot3_##S(x, x) + tiny;                                                           \
  }                                                                                          \
}                                                                                            \
/* phase 3: out[b, i, :] = (e1[i], b[i] / bn, e3[i]) */                                     \
void frame_last_##S(const T* e1, const T* bo, const T* bn, const T* e3, T* out, int64_t n) { \
  for (int64_t b = 0; b < n; ++b) for (int i = 0; i < 3; ++i) {                             \
    T* o = out + 9 * b + 3 * i; o[0] = e1[3 * b + i]; o[1] = bo[3 * b + i] / bn[b]; o[2] = e3[3 * b + i]; \
  }                                                                                          \
}
FRAME(float, f32)
FRAME(double, f64)
#pragma GCC pop_options
"""

#: ``-ffast-math`` lets gcc call glibc's vector ``log1p`` (libmvec, glibc >= 2.35) in the simd
#: loops. It is given to the compile step only: linking with it would add gcc's
#: ``crtfastmath.o``, which sets flush-to-zero for the whole process when the library loads.
_FLAGS = ("-O3", "-march=native", "-ffast-math", "-fopenmp-simd", "-fPIC", "-std=c99")
_LIBS = ("-lmvec", "-lm")
_lock = threading.Lock()
_state: dict[str, object] = {"library": None, "tried": False, "enabled": os.environ.get("EQUIEVO_NATIVE", "1") != "0"}
_pool: ThreadPoolExecutor | None = None
_pool_key: tuple[int, int] = (0, 0)


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "equievo"


def _cpu_key() -> str:
    try:
        flags = next((line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")), "")
    except OSError:
        flags = ""
    return flags


def _build() -> ctypes.CDLL | None:
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        logger.warning(
            "equievo.modules.native: no C compiler (cc/gcc) found; the per-edge products of Eq. 2 "
            "run as plain torch ops (same numbers, slower)"
        )
        return None
    key = "\n".join((_SOURCE, " ".join(_FLAGS), " ".join(_LIBS), "compile, then link", compiler, _cpu_key()))
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    path = _cache_dir() / f"equievo_native_{digest}.so"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
            source, obj, target = Path(tmp) / "kernels.c", Path(tmp) / "kernels.o", Path(tmp) / "kernels.so"
            source.write_text(_SOURCE)
            for command in (
                [compiler, *_FLAGS, "-c", str(source), "-o", str(obj)],
                [compiler, "-shared", str(obj), "-o", str(target), *_LIBS],
            ):
                result = subprocess.run(command, capture_output=True, text=True, check=False)
                if result.returncode != 0:
                    logger.warning(
                        "equievo.modules.native: building the C kernels (%s) failed (exit %d): %s; "
                        "using plain torch ops",
                        " ".join(command),
                        result.returncode,
                        result.stderr.strip()[-500:],
                    )
                    return None
            os.replace(target, path)
        logger.info("equievo.modules.native: built %s", path)
    lib = ctypes.CDLL(str(path))
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for suffix in ("f32", "f64"):
        getattr(lib, f"gram_slog_{suffix}").argtypes = [ptr, ptr, ptr, i64, i64]
        getattr(lib, f"gram_slog_backward_{suffix}").argtypes = [ptr, ptr, ptr, ptr, i64, i64]
        getattr(lib, f"basis_outer_{suffix}").argtypes = [ptr, ptr, ptr, i64, i64, i64]
        getattr(lib, f"basis_apply_{suffix}").argtypes = [ptr, ptr, ptr, i64, i64, i64]
        getattr(lib, f"basis_grad_{suffix}").argtypes = [ptr, ptr, ptr, i64, i64, i64]
        getattr(lib, f"tanh_{suffix}").argtypes = [ptr, ptr, i64]
        real = ctypes.c_float if suffix == "f32" else ctypes.c_double
        getattr(lib, f"frame_sqnorm_{suffix}").argtypes = [ptr, ptr, i64, real]
        getattr(lib, f"frame_first_{suffix}").argtypes = [ptr] * 8 + [i64, i64, real, real]
        getattr(lib, f"frame_e1_{suffix}").argtypes = [ptr, ptr, ptr, i64]
        getattr(lib, f"frame_second_{suffix}").argtypes = [ptr] * 7 + [i64, i64, real, real]
        getattr(lib, f"frame_last_{suffix}").argtypes = [ptr] * 5 + [i64]
    return lib


def library() -> ctypes.CDLL | None:
    """The compiled kernels (built on first use), or ``None`` when disabled or unavailable."""
    if not _state["enabled"]:
        return None
    if not _state["tried"]:
        with _lock:
            if not _state["tried"]:
                try:
                    _state["library"] = _build()
                except OSError as error:  # unwritable cache, a library that does not load
                    logger.warning("equievo.modules.native: C kernels unavailable (%s); using plain torch ops", error)
                    _state["library"] = None
                _state["tried"] = True
    return _state["library"]  # type: ignore[return-value]


def set_enabled(enabled: bool) -> None:
    """Turns the C kernels on or off for this process (off: the plain torch ops)."""
    _state["enabled"] = bool(enabled)


def is_enabled() -> bool:
    """Whether the C kernels are switched on (they may still be unavailable)."""
    return bool(_state["enabled"])


@contextlib.contextmanager
def disabled():
    """Context in which every caller runs the plain torch ops (e.g. to count their FLOPs)."""
    before = _state["enabled"]
    _state["enabled"] = False
    try:
        yield
    finally:
        _state["enabled"] = before


def _usable(*tensors: torch.Tensor) -> ctypes.CDLL | None:
    first = tensors[0]
    if first.dtype not in (torch.float32, torch.float64) or first.device.type != "cpu":
        return None
    if any(t.dtype != first.dtype or t.device != first.device for t in tensors):
        return None
    return library()


def _run(fn, n: int, pointers: list[tuple[int, int]], *sizes: int) -> None:
    """Calls ``fn(*pointers, rows, *sizes)``, split by rows over torch's thread count.

    ``pointers`` holds ``(address, bytes per row)`` of each array (0 for a NULL array).
    """
    global _pool, _pool_key
    threads = torch.get_num_threads()
    if threads <= 1 or n < SPLIT_MIN_ROWS:
        fn(*(addr or None for addr, _ in pointers), n, *sizes)
        return
    if _pool is None or _pool_key != (os.getpid(), threads):  # a forked child has none of the threads
        _pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="equievo-native")
        _pool_key = (os.getpid(), threads)
    bounds = [n * t // threads for t in range(threads + 1)]
    futures = [
        _pool.submit(fn, *((addr + lo * row if addr else None) for addr, row in pointers), hi - lo, *sizes)
        for lo, hi in itertools.pairwise(bounds)
        if hi > lo
    ]
    for future in futures:
        future.result()


def _suffix(t: torch.Tensor) -> str:
    return "f32" if t.dtype == torch.float32 else "f64"


def gram_slog(basis: torch.Tensor, with_slope: bool) -> tuple[torch.Tensor, torch.Tensor | None] | None:
    """``signed_log1p`` of the upper triangle of ``basis^T basis`` and its slope.

    Args:
        basis: ``[E, 3, k]``.
        with_slope: also return ``1 / (1 + |gram|)`` (for the backward pass).

    Returns:
        ``(sign(g) log(1 + |g|) [E, k (k + 1) / 2], slope or None)`` with ``g`` the
        triangle in row-major order; ``None``: not applicable (use the torch ops).
    """
    k = basis.shape[-1]
    if basis.ndim != 3 or basis.shape[1] != 3 or k > KMAX:
        return None
    lib = _usable(basis)
    if lib is None:
        return None
    basis = basis.contiguous()
    n, nt = basis.shape[0], k * (k + 1) // 2
    out = basis.new_empty(n, nt)
    slope = basis.new_empty(n, nt) if with_slope else None
    item = basis.element_size()
    _run(
        getattr(lib, f"gram_slog_{_suffix(basis)}"),
        n,
        [
            (basis.data_ptr(), 3 * k * item),
            (out.data_ptr(), nt * item),
            (slope.data_ptr() if slope is not None else 0, nt * item),
        ],
        k,
    )
    return out, slope


def gram_slog_backward(basis: torch.Tensor, grad: torch.Tensor, slope: torch.Tensor) -> torch.Tensor | None:
    """Gradient of ``gram_slog`` w.r.t. ``basis``: ``basis (D + D^T)``, ``D`` the upper-triangular ``grad * slope``.

    Args:
        basis: ``[E, 3, k]``. grad: ``[E, k (k + 1) / 2]``. slope: as ``gram_slog`` returned it.

    Returns:
        ``[E, 3, k]``, or ``None``: not applicable.
    """
    k = basis.shape[-1]
    nt = k * (k + 1) // 2
    if basis.ndim != 3 or basis.shape[1] != 3 or k > KMAX or grad.shape != (basis.shape[0], nt):
        return None
    lib = _usable(basis, grad, slope)
    if lib is None:
        return None
    basis, grad, slope = basis.contiguous(), grad.contiguous(), slope.contiguous()
    out = torch.empty_like(basis)
    item = basis.element_size()
    _run(
        getattr(lib, f"gram_slog_backward_{_suffix(basis)}"),
        basis.shape[0],
        [
            (basis.data_ptr(), 3 * k * item),
            (grad.data_ptr(), nt * item),
            (slope.data_ptr(), nt * item),
            (out.data_ptr(), 3 * k * item),
        ],
        k,
    )
    return out


def basis_outer(basis: torch.Tensor, grad: torch.Tensor) -> torch.Tensor | None:
    """``basis^T @ grad`` per row, ``[E, 3, k] x [E, 3, m] -> [E, k, m]`` (a contraction over 3).

    The gradient of ``basis @ coeff`` w.r.t. ``coeff``; ``None``: not applicable.
    """
    if basis.ndim != 3 or grad.ndim != 3 or basis.shape[1] != 3 or grad.shape[:2] != basis.shape[:2]:
        return None
    lib = _usable(basis, grad)
    if lib is None:
        return None
    basis, grad = basis.contiguous(), grad.contiguous()
    (n, _, k), m = basis.shape, grad.shape[-1]
    out = basis.new_empty(n, k, m)
    item = basis.element_size()
    _run(
        getattr(lib, f"basis_outer_{_suffix(basis)}"),
        n,
        [(basis.data_ptr(), 3 * k * item), (grad.data_ptr(), 3 * m * item), (out.data_ptr(), k * m * item)],
        k,
        m,
    )
    return out


def _small_products(a: torch.Tensor, c: torch.Tensor, a_width: int) -> tuple[ctypes.CDLL, int, int, int] | None:
    """Checks ``a [E, 3, a_width]`` and ``c [E, k, m]``; returns ``(library, E, k, m)`` or ``None``."""
    if a.ndim != 3 or c.ndim != 3 or a.shape[1] != 3 or a.shape[0] != c.shape[0]:
        return None
    if a.shape[2] != a_width:
        return None
    lib = _usable(a, c)
    if lib is None:
        return None
    return lib, c.shape[0], c.shape[1], c.shape[2]


def basis_apply(basis: torch.Tensor, coeff: torch.Tensor) -> torch.Tensor | None:
    """``basis @ coeff`` per row, ``[E, 3, k] x [E, k, m] -> [E, 3, m]``; ``None``: not applicable."""
    if coeff.ndim != 3 or basis.ndim != 3:
        return None
    found = _small_products(basis, coeff, coeff.shape[1])
    if found is None:
        return None
    lib, n, k, m = found
    basis, coeff = basis.contiguous(), coeff.contiguous()
    out = basis.new_empty(n, 3, m)
    item = basis.element_size()
    _run(
        getattr(lib, f"basis_apply_{_suffix(basis)}"),
        n,
        [(basis.data_ptr(), 3 * k * item), (coeff.data_ptr(), k * m * item), (out.data_ptr(), 3 * m * item)],
        k,
        m,
    )
    return out


def basis_grad(grad: torch.Tensor, coeff: torch.Tensor) -> torch.Tensor | None:
    """``grad @ coeff^T`` per row, ``[E, 3, m] x [E, k, m] -> [E, 3, k]`` (the basis gradient of
    ``basis @ coeff``); ``None``: not applicable."""
    if coeff.ndim != 3 or grad.ndim != 3:
        return None
    found = _small_products(grad, coeff, coeff.shape[2])
    if found is None:
        return None
    lib, n, k, m = found
    grad, coeff = grad.contiguous(), coeff.contiguous()
    out = grad.new_empty(n, 3, k)
    item = grad.element_size()
    _run(
        getattr(lib, f"basis_grad_{_suffix(grad)}"),
        n,
        [(grad.data_ptr(), 3 * m * item), (coeff.data_ptr(), k * m * item), (out.data_ptr(), 3 * k * item)],
        k,
        m,
    )
    return out


def tanh(x: torch.Tensor) -> torch.Tensor | None:
    """``torch.tanh(x)`` by glibc's vector ``tanh`` (same values to about 1 ulp); ``None``: not applicable."""
    lib = _usable(x)
    if lib is None:
        return None
    x = x.contiguous()
    out = torch.empty_like(x)
    item = x.element_size()
    _run(getattr(lib, f"tanh_{_suffix(x)}"), x.numel(), [(x.data_ptr(), item), (out.data_ptr(), item)])
    return out


def orthonormal_frame(
    u: torch.Tensor, v: torch.Tensor, gravity: torch.Tensor, fallbacks: torch.Tensor, eps: float, tiny: float
) -> torch.Tensor | None:
    """``equievo.modules.frames.orthonormal_frame`` for ``[B, 3]`` inputs, without autograd.

    Four kernel phases (the blends of ``e1`` and ``e2`` over the candidates, one pass per
    sample each) with the three square roots and the cross product ``e3 x e1`` taken by
    torch in between, so the frame is bitwise the one of the torch ops (tested); about 25
    calls instead of about 250 small ops at ``K = 6`` candidates.

    Args:
        u: ``[B, 3]``. v: ``[B, 3]``. gravity: ``[B, 3]``. fallbacks: ``[B, 3, K]``.
        eps: blend scale. tiny: squared-norm floor.

    Returns:
        ``[B, 3, 3]`` frame (columns ``e1, e2, e3``), or ``None``: not applicable.
    """
    if u.ndim != 2 or u.shape[-1] != 3 or v.shape != u.shape or gravity.shape != u.shape:
        return None
    if fallbacks.ndim != 3 or fallbacks.shape[:2] != u.shape:
        return None
    lib = _usable(u, v, gravity, fallbacks)
    if lib is None:
        return None
    u, v, gravity, fallbacks = u.contiguous(), v.contiguous(), gravity.contiguous(), fallbacks.contiguous()
    n, k, sx = u.shape[0], fallbacks.shape[-1], _suffix(u)
    sq = u.new_empty(n)
    getattr(lib, f"frame_sqnorm_{sx}")(gravity.data_ptr(), sq.data_ptr(), n, tiny)
    g_norm = sq.sqrt()
    e3, a, sq = u.new_empty(n, 3), u.new_empty(n, 3), u.new_empty(n)
    getattr(lib, f"frame_first_{sx}")(
        u.data_ptr(), v.data_ptr(), gravity.data_ptr(), g_norm.data_ptr(), fallbacks.data_ptr(),
        e3.data_ptr(), a.data_ptr(), sq.data_ptr(), n, k, eps, tiny,
    )  # fmt: skip
    a_norm = sq.sqrt()
    e1, b, sq = u.new_empty(n, 3), u.new_empty(n, 3), u.new_empty(n)
    getattr(lib, f"frame_e1_{sx}")(a.data_ptr(), a_norm.data_ptr(), e1.data_ptr(), n)
    cross = torch.linalg.cross(e3, e1, dim=-1)
    getattr(lib, f"frame_second_{sx}")(
        v.data_ptr(), e3.data_ptr(), e1.data_ptr(), cross.data_ptr(), fallbacks.data_ptr(),
        b.data_ptr(), sq.data_ptr(), n, k, eps, tiny,
    )  # fmt: skip
    b_norm = sq.sqrt()
    out = u.new_empty(n, 3, 3)
    getattr(lib, f"frame_last_{sx}")(e1.data_ptr(), b.data_ptr(), b_norm.data_ptr(), e3.data_ptr(), out.data_ptr(), n)
    return out
