"""Recording the "drjit" backend's phases once and replaying them (``dr.freeze``).

Tracing (one Python call per Dr.Jit operation) and assembling the kernels' code cost far more
host time than the small kernels themselves. The work between two host round trips (a size
read back, a compress) is written as a *phase*: ``fn(static, *arrays)``, where ``static`` holds
every Python value the traced code depends on (types, modes, sizes that are fixed per
configuration, literals) and ``arrays`` every Dr.Jit input (evaluated arrays; the scalars that
change between calls as opaque arrays). :func:`run` records each phase once per ``static``
with ``dr.freeze`` and afterwards replays its kernels with the new inputs (other widths
included) without tracing.

Invariants of a phase body (what replaying needs): no readback, no compress, no Python decision
on ``dr.width`` of an input whose width varies, no opaque scalar made there (they are inputs),
and every kernel whose size varies reads one input of exactly its size directly (not by a
gather): Dr.Jit infers a replayed kernel's size from its inputs.
"""

from __future__ import annotations

import collections
import os

import drjit as dr

FREEZE = hasattr(dr, "freeze") and os.environ.get("VMR_DRJIT_FREEZE", "1") != "0"  # 0: trace every call
_FROZEN_MAX = 64
_frozen_cache: collections.OrderedDict = collections.OrderedDict()


def _spec(x):
    """The NamedTuple structure of a phase argument or result (None: anything else; kids None:
    no NamedTuple inside). ``dr.freeze`` traverses plain tuples (fast) but not NamedTuples, so
    :func:`run` passes them as plain tuples and rebuilds them on the other side."""
    if isinstance(x, tuple):
        kids = tuple(_spec(v) for v in x)
        nested = any(k is not None for k in kids)
        if hasattr(type(x), "_fields"):
            return type(x), (kids if nested else None)
        if nested:
            return tuple, kids
    return None


def _to_plain(spec, x):
    """``x`` with every NamedTuple that ``spec`` names replaced by a plain tuple."""
    if spec is None:
        return x
    if spec[1] is None:
        return tuple(x)
    return tuple([_to_plain(k, v) for k, v in zip(spec[1], x)])


def _from_plain(spec, x):
    """The inverse of :func:`_to_plain`: the NamedTuples of ``spec`` rebuilt from plain tuples."""
    if spec is None:
        return x
    kind, kids = spec
    values = x if kids is None else [_from_plain(k, v) for k, v in zip(kids, x)]
    return tuple(values) if kind is tuple else kind(*values)


class _Phase:
    """A frozen function's configuration and argument structure, in the closure of the frozen
    body: one opaque object with a precomputed hash (``dr.freeze`` traverses the closure on
    every call; a tuple would be traversed entry by entry)."""

    __slots__ = ("fn", "static", "args", "result", "_hash")

    def __init__(self, fn, static, args):
        self.fn, self.static, self.args, self.result = fn, static, args, None
        self._hash = hash((fn, static))

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return self is other

    def body(self, *flat):
        result = self.fn(self.static, *(_from_plain(s, x) for s, x in zip(self.args, flat)))
        self.result = _spec(result)
        return _to_plain(self.result, result)


def run(fn, static, *arrays, widths=()):
    """``fn(static, *arrays)``, frozen per (fn, static) when :data:`FREEZE` (see above).

    ``widths``: the widths of the inputs whose width varies between calls. Where one is 1 the
    call is not frozen: Dr.Jit folds a gather from a one-entry array into a broadcast, so a
    kernel could lose the input its size is inferred from."""
    if not FREEZE or (widths and min(widths) < 2):
        return fn(static, *arrays)
    key = (fn, static)
    entry = _frozen_cache.get(key)
    if entry is None:  # a configuration seen once is traced as usual (recording costs more)
        _frozen_cache[key] = False
        if len(_frozen_cache) > _FROZEN_MAX:
            _frozen_cache.popitem(last=False)
        return fn(static, *arrays)
    if entry is False:  # seen before: record it
        phase = _Phase(fn, static, tuple(_spec(x) for x in arrays))
        # (a few recordings per phase and configuration: Dr.Jit records again where inputs
        # change between aligned and unaligned memory, or their widths start or stop coinciding)
        entry = _frozen_cache[key] = phase, dr.freeze(lambda *a: phase.body(*a), limit=16, warn_after=1 << 30)
        if len(_frozen_cache) > _FROZEN_MAX:
            _frozen_cache.popitem(last=False)
    else:
        _frozen_cache.move_to_end(key)
    phase, frozen = entry
    result = frozen(*(_to_plain(s, x) for s, x in zip(phase.args, arrays)))
    return _from_plain(phase.result, result)
