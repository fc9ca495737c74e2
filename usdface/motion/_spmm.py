"""The parallel CSR x dense kernel of :class:`usdface.motion.deform.Deformer` (numba, optional).

Its own module so that numba can cache the compiled kernel (``cache=True`` needs a module-level function):
compiling it costs about 2.6 s, paid once per installation instead of once per process. The cache lives in
``NUMBA_CACHE_DIR`` when that is set, else in this package's ``__pycache__``, else in the user's cache folder;
with none writable the kernel is compiled in each process (:func:`usdface.geometry._frames.compiled`).
"""

import numba
import numpy as np

from usdface.geometry._frames import compiled


def spmm_fv3(indptr, indices, data, rows, Q, out, block):
    """out[f, i] = sum_j W[i, j] Q[j, 3 f : 3 f + 3] for the listed rows i of the CSR W (its arrays);
    Q (S, F*3) float32, out (F, V, 3) float32; ``block`` rows per thread's task."""
    # a fresh per-row accumulator (no aliasing: it vectorises), written straight into the frame-major layout
    nrows = rows.shape[0]
    ncol = Q.shape[1]
    nblocks = (nrows + block - 1) // block
    for b in numba.prange(nblocks):
        r1 = min(nrows, b * block + block)
        for k in range(b * block, r1):
            i = rows[k]
            a = np.zeros(ncol, np.float32)
            for p in range(indptr[i], indptr[i + 1]):
                w = data[p]
                j = indices[p]
                for c in range(ncol):
                    a[c] += w * Q[j, c]
            for f in range(ncol // 3):
                out[f, i, 0] = a[3 * f]
                out[f, i, 1] = a[3 * f + 1]
                out[f, i, 2] = a[3 * f + 2]


spmm_fv3 = compiled(spmm_fv3, parallel=True, fastmath=True)
