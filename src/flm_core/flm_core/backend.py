r"""The arithmetic the control laws and the plant are written in: Python floats, or numpy over runs.

Each control law (:mod:`flm_core.laws`), the amplifier and interlock (:mod:`flm_core.plant`) and the
exact ZOH map (:mod:`flm_core.stepper`) are written *once*, as expressions over values that are
either Python floats (one run: the nodes and ``flm sim``) or numpy arrays over a batch axis
(``flm sweep``, ``flm tune``). Plain ``+ - * /``, comparisons and ``&``/``|`` are the same code for
both; the few operations that are not (``abs`` and ``sqrt`` of an array, a power, the sign, a
clamp, a select) come from a backend the caller picks: :data:`SCALAR` or :data:`ARRAY`.

Why not numpy everywhere? A numpy operation on a 4-element array costs ~1 us against ~30 ns
for a float operation; ``flm sim`` runs the law and the plant in ~4 us per sample on floats.

Why the two backends give the *same numbers*: run ``i`` of a batch must be, bit for bit, the single
run with its parameters (the power law :math:`|s|^p` is not Lipschitz at 0, so in the sliding
regime a one-ulp difference grows to ~1e-8 rad). numpy's elementwise ``+ - * /``, ``abs``,
``sqrt``, ``minimum``/``maximum`` round exactly like Python's float operations, so the same
expression evaluated in the same order gives the same bits. The exception is the power:
``numpy.power`` is a SIMD approximation that differs from the C library's ``pow`` (what Python's
``**`` calls) in the last bit for a few per cent of inputs, so :func:`libm_power` reproduces
``pow`` elementwise.

A matrix-vector product is the other exception: ``phi @ x`` goes to the BLAS, whose summation order
depends on the kernel, the sizes and whether the matrices are stacked. :func:`ordered_dot` sums the
products in one written order (pairwise halving) from ``*`` and ``+`` only, on floats or arrays
alike, so a state of any size steps to the same bits alone or in a batch.

This module has no rclpy import.
"""

from __future__ import annotations

import functools
import math
import operator
from itertools import repeat

import numpy as np

__all__ = ['ScalarMath', 'ArrayMath', 'SCALAR', 'ARRAY', 'libm_power', 'halving_tree', 'ordered_dot',
           'ordered_rows', 'ordered_matvec']


def _sign(x: float) -> float:
    return math.copysign(1.0, x) if x else 0.0


def _clip(x: float, low: float, high: float) -> float:
    # min(high, max(low, x)) (NaN gives low, as there), without the builtins' call overhead
    return low if not x >= low else (high if x > high else x)


def _where(condition, if_true, if_false):
    return if_true if condition else if_false


class ScalarMath:
    """Operations on Python floats and bools (one run)."""

    name = 'scalar'
    abs = staticmethod(abs)
    sqrt = staticmethod(math.sqrt)
    power = staticmethod(operator.pow)
    sign = staticmethod(_sign)
    clip = staticmethod(_clip)
    where = staticmethod(_where)
    isfinite = staticmethod(math.isfinite)
    logical_not = staticmethod(operator.not_)
    floor = staticmethod(math.floor)
    matvec = staticmethod(operator.matmul)

    @staticmethod
    def zeros(runs: int | None) -> float:
        """The zero of a per-run state."""
        return 0.0

    @staticmethod
    def falses(runs: int | None) -> bool:
        """The false of a per-run flag."""
        return False


def _array_clip(x, low, high):
    return np.minimum(np.maximum(x, low), high)


class ArrayMath:
    """The same operations elementwise on numpy arrays (a batch of runs on the last axis)."""

    name = 'array'
    abs = staticmethod(np.abs)
    sqrt = staticmethod(np.sqrt)
    sign = staticmethod(np.sign)
    clip = staticmethod(_array_clip)
    where = staticmethod(np.where)
    isfinite = staticmethod(np.isfinite)
    logical_not = staticmethod(np.logical_not)
    floor = staticmethod(np.floor)

    @staticmethod
    def matvec(matrix, vectors):
        """``matrix @ v`` for each row ``v`` of ``vectors`` (R, n): numpy's own ``matrix @ v``.

        ``matmul`` of the 2-D matrix against the stack (R, n, 1) runs the kernel of the single
        product once per run (checked by tests/core/test_backend.py); a materialized (R, n, n)
        stack would not (its 5 x 5 products are summed in another order).
        """
        return np.matmul(matrix, vectors[..., None])[..., 0]

    @staticmethod
    def power(base, exponent):
        """``base ** exponent`` rounded as the C library's ``pow`` (:func:`libm_power`)."""
        return libm_power(base, exponent)

    @staticmethod
    def zeros(runs: int) -> np.ndarray:
        """Zeros, one per run."""
        return np.zeros(runs)

    @staticmethod
    def falses(runs: int) -> np.ndarray:
        """False, one per run."""
        return np.zeros(runs, dtype=bool)


def _instance(cls):
    """An instance holding the operations as instance attributes (a faster lookup per call)."""
    backend = cls()
    for name in dir(cls):
        if not name.startswith('_'):
            setattr(backend, name, getattr(cls, name))
    return backend


SCALAR = _instance(ScalarMath)
ARRAY = _instance(ArrayMath)


def libm_power(base: np.ndarray, exponent) -> np.ndarray:
    """``base ** exponent`` elementwise, equal to Python's float ``**`` (the C library's ``pow``).

    ``numpy.power`` is a different approximation (SIMD, or ``sqrt`` for 0.5) that differs in the last
    bit for some inputs. For ``exponent = 0.5`` the correctly rounded ``sqrt`` is used where the
    exact root is not within 0.05 ulp of a rounding midpoint, since only there can a ``pow`` with
    an error below 0.55 ulp round the other way (glibc's is below 0.52); ``pow`` itself is called
    for the remaining ~10 % of elements. Other exponents call ``pow`` for every element.

    Parameters
    ----------
    base : ndarray of float
        Non-negative values.
    exponent : float or ndarray of float
        The power, one for all elements or one per element (broadcast to ``base``).

    Returns
    -------
    ndarray
        Same shape as ``base``.
    """
    base = np.asarray(base, dtype=float)
    if np.ndim(exponent) == 0:
        if exponent == 0.5:
            return _libm_sqrt(base)
        flat = base.ravel().tolist()
        return np.fromiter(map(pow, flat, repeat(float(exponent))), float,
                           count=len(flat)).reshape(base.shape)
    exponent = np.broadcast_to(np.asarray(exponent, dtype=float), base.shape)
    half = exponent == 0.5
    out = np.empty(base.shape)
    out[half] = _libm_sqrt(base[half])
    other = ~half
    if other.any():
        values = base[other].tolist()
        out[other] = np.fromiter(map(pow, values, exponent[other].tolist()), float, count=len(values))
    return out


def _libm_sqrt(base: np.ndarray) -> np.ndarray:
    """``base ** 0.5`` as the C library's ``pow`` rounds it (see :func:`libm_power`)."""
    root = np.sqrt(base)
    # exact residual base - root**2 (Veltkamp split, every step exact), then compare it with
    # 0.45 of the distance to the midpoint, 0.5 * 2 root ulp(root)
    high = root * 134217729.0
    high -= root
    np.subtract(root * 134217729.0, high, out=high)
    low = root - high
    residual = base - high * high
    residual -= (2.0 * high) * low
    residual -= low * low
    np.abs(residual, out=residual)
    scale = np.spacing(root)
    scale *= root
    scale *= 0.9
    near = np.flatnonzero(residual > scale)
    if near.size:
        root[near] = [value ** 0.5 for value in base[near].tolist()]
    return root


def halving_tree(n: int):
    """The summation order of :func:`ordered_dot` over ``n`` terms, as nested pairs of term indices.

    The terms are padded to a power-of-two count ``m`` and folded: term ``j`` plus term ``j + m/2``
    for ``j < m/2``, repeated until one is left; a padding term is left out rather than added (it
    would add an exact zero). Four terms give ``((0, 2), (1, 3))``.
    """
    if n < 1:
        raise ValueError(f'a sum needs at least one term, not {n}')
    nodes = list(range(n)) + [None] * ((1 << (n - 1).bit_length()) - n)
    while len(nodes) > 1:
        half = len(nodes) // 2
        nodes = [a if b is None else (a, b) for a, b in zip(nodes[:half], nodes[half:])]
    return nodes[0]


def _expression(node, row: str = '', used=None) -> str | None:
    """The sum of ``node``'s terms; a term not in ``used`` is left out as a padding term is."""
    if isinstance(node, int):
        return f'p{row}{node} * x{node}' if used is None or node in used else None
    left, right = _expression(node[0], row, used), _expression(node[1], row, used)
    if left is None or right is None:
        return left if right is None else right
    return f'({left} + {right})'


def _compiled(name: str, source: str):
    namespace: dict = {}
    exec(compile(source, f'<{name}>', 'exec'), namespace)  # noqa: S102  (source generated here)
    return namespace['f']


@functools.cache
def ordered_dot(n: int):
    r"""``dot(p, x)``: :math:`\sum_j p_j x_j` over ``n`` terms in the order of :func:`halving_tree`.

    ``p`` and ``x`` are ``n`` values each: floats (one row of a matrix and one state), or arrays
    that broadcast (a column of every row, shape (rows,) or (rows, R), and a state entry of every
    run, shape (R,)). For four terms the order is ``(p0 x0 + p2 x2) + (p1 x1 + p3 x3)``, that of
    :func:`flm_core.stepper.zoh_map` (numpy's own 4 x 4 product on this project's machines).

    Why halving: it extends the four-state order, it is built of ``*`` and ``+`` only, which
    round alike on floats and on numpy arrays whatever their shape or layout (so one run and run
    ``r`` of a batch give the same bits), and its depth is ``log2 n``. Why generated: the sum is
    written out as one expression for each ``n``, from :func:`halving_tree`, because on floats a
    Python loop over the terms costs several times the expression and a numpy call on a short
    vector costs more still (~1 us against ~15 ns for a float operation).
    """
    source = (f'def f(p, x):\n'
              f'    {", ".join(f"p{j}" for j in range(n))}, = p\n'
              f'    {", ".join(f"x{j}" for j in range(n))}, = x\n'
              f'    return {_expression(halving_tree(n))}\n')
    dot = _compiled(f'ordered_dot({n})', source)
    dot.__doc__ = f'sum of p[j] * x[j] over {n} terms in the halving order (flm_core.backend)'
    return dot


@functools.cache
def ordered_rows(rows: int, n: int, affine: bool = False, nonzero: tuple | None = None):
    """Every row of a matrix times a vector on floats, each row summed as :func:`ordered_dot` sums it.

    ``f(p, x)`` returns the tuple of ``dot(p[i n : (i + 1) n], x)`` for ``i < rows`` (``p`` the
    matrix's ``rows * n`` entries, row-major); with ``affine``, ``f(p, g, x, u, inc)`` returns
    ``dot(row_i, x) + g[i] * u + inc[i]``, :func:`flm_core.stepper.zoh_map_n` of every row. The
    same expressions as one row at a time, bit for bit, in one generated function: a call per row
    (and its unpacking of ``x``) costs about as much as the row's arithmetic.

    ``nonzero``, a tuple per row of the column indices whose entries are not exactly zero (the
    structure of a sparse output map such as a beam's joint map), leaves the other terms out of
    the same tree, as padding is: adding the exact zero they contribute changes no sum except a
    zero's sign, so the values are :func:`ordered_dot`'s (on a beam's joint map, 12 of 48 terms:
    the single plant's output map from 5.1 to about 1.5 us a sample, profiled).
    """
    tree = halving_tree(n)
    terms = [_expression(tree, f'{i}_', None if nonzero is None else set(nonzero[i]))
             for i in range(rows)]
    terms = ['0.0' if term is None else term for term in terms]
    if affine:
        terms = [f'{term} + g{i} * u + i{i}' for i, term in enumerate(terms)]
    lines = [f'    {", ".join(f"p{i}_{j}" for i in range(rows) for j in range(n))}, = p',
             f'    {", ".join(f"x{j}" for j in range(n))}, = x']
    if affine:
        lines += [f'    {", ".join(f"g{i}" for i in range(rows))}, = g',
                  f'    {", ".join(f"i{i}" for i in range(rows))}, = inc']
    arguments = 'p, g, x, u, inc' if affine else 'p, x'
    source = f'def f({arguments}):\n' + '\n'.join(lines) + f'\n    return ({", ".join(terms)},)\n'
    function = _compiled(f'ordered_rows({rows}, {n})', source)
    function.__doc__ = (f'{rows} rows of {n} terms, each summed in the halving order'
                        f'{" plus g u + inc" if affine else ""} (flm_core.backend)')
    return function


def ordered_matvec(matrix, x):
    """``matrix @ x`` with every row summed by :func:`ordered_dot`.

    Parameters
    ----------
    matrix : ndarray, shape (rows, n), or (rows, n, R) for R runs (runs last)
        One matrix, or one per run.
    x : array_like, shape (n,), or (n, R) for R runs (or (n, 1): the same vector for every run)
        The vector(s).

    Returns
    -------
    ndarray, shape (rows,), or (rows, R)
    """
    matrix = np.asarray(matrix, dtype=float)
    columns = [matrix[:, j] for j in range(matrix.shape[1])]
    return np.asarray(ordered_dot(len(columns))(columns, list(x)), dtype=float)
