"""Fixed-sparsity QP assembly: blocks of a matrix named once, their values written every step.

The matrix pattern is fixed when the controller is built. Each block reserves its entries (a
row/column list) once; each step only writes values into the block's slots, and the CSC data
array is one gather (``values[perm]``). An entry that is zero on a given step keeps its place in
the pattern, so OSQP's ``update(Px=..., Ax=...)`` always sees the same structure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


class SparseBuilder:
    """Collects named blocks of (row, col) entries, then freezes them into a CSC pattern."""

    def __init__(self, shape: tuple[int, int], *, upper: bool = False):
        self.shape = shape
        self.upper = upper  # P for OSQP: only the upper triangle is stored
        self._rows: list[np.ndarray] = []
        self._cols: list[np.ndarray] = []
        self._n = 0
        self.blocks: dict[str, slice] = {}
        self.frozen = False

    def add(self, name: str, rows, cols) -> slice:
        if self.frozen:
            raise RuntimeError("pattern is frozen")
        rows = np.asarray(rows, dtype=np.int64).ravel()
        cols = np.asarray(cols, dtype=np.int64).ravel()
        if rows.shape != cols.shape:
            raise ValueError(f"block {name}: rows {rows.shape} and cols {cols.shape} differ")
        if self.upper and np.any(rows > cols):
            raise ValueError(f"block {name}: entries below the diagonal in an upper-triangular pattern")
        if rows.size and (rows.min() < 0 or rows.max() >= self.shape[0] or cols.min() < 0 or cols.max() >= self.shape[1]):
            raise ValueError(f"block {name}: index out of range for shape {self.shape}")
        if name in self.blocks:
            raise ValueError(f"block {name} already exists")
        sl = slice(self._n, self._n + rows.size)
        self._rows.append(rows)
        self._cols.append(cols)
        self._n += rows.size
        self.blocks[name] = sl
        return sl

    def freeze(self):
        """Fix the pattern: builds the CSC index arrays and the gather permutation."""
        rows = np.concatenate(self._rows) if self._rows else np.zeros(0, np.int64)
        cols = np.concatenate(self._cols) if self._cols else np.zeros(0, np.int64)
        key = cols * self.shape[0] + rows
        if np.unique(key).size != key.size:
            raise ValueError("two blocks claim the same matrix entry")
        perm = np.lexsort((rows, cols))  # CSC order: by column, then row
        self.perm = perm
        self.indices = rows[perm].astype(np.int32)
        counts = np.bincount(cols, minlength=self.shape[1])
        self.indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        self.values = np.zeros(self._n)
        self.frozen = True
        return self

    @property
    def nnz(self) -> int:
        return self._n

    def data(self) -> np.ndarray:
        """CSC data array of the current values."""
        return self.values[self.perm]

    def matrix(self) -> sp.csc_matrix:
        """The current matrix as CSC with the full pattern (explicit zeros kept)."""
        m = sp.csc_matrix((self.data(), self.indices.copy(), self.indptr.copy()), shape=self.shape)
        return m


@dataclass
class QPData:
    """``min 1/2 z^T P z + q^T z  s.t.  l <= A z <= u`` with P upper triangular (CSC patterns)."""

    P: SparseBuilder
    q: np.ndarray
    A: SparseBuilder
    l: np.ndarray
    u: np.ndarray

    def full_P(self) -> sp.csc_matrix:
        Pu = self.P.matrix()
        return (Pu + sp.triu(Pu, k=1).T).tocsc()

    def objective(self, z: np.ndarray) -> float:
        return float(0.5 * z @ (self.full_P() @ z) + self.q @ z)


@dataclass(frozen=True)
class QPRecord:
    """One QP exactly as the backend saw it, with the warm start it was given and its answer.

    ``min 1/2 z^T P z + q^T z  s.t.  l <= A z <= u``; ``P`` is the upper triangle (CSC), as OSQP
    takes it. ``z_warm`` / ``y_warm`` are ``None`` for a cold start. ``z`` / ``y`` are the
    backend's primal and dual answer (``None`` when it failed), ``status`` its status value
    before the controller's own checks and ``iterations`` its iteration count. Used by the
    benchmark suite and the C export (``SequentialMPC.record_qp``); never on the hot path unless
    asked for.
    """

    t: float
    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    z_warm: np.ndarray | None
    y_warm: np.ndarray | None
    z: np.ndarray | None
    y: np.ndarray | None
    status: str
    iterations: int
