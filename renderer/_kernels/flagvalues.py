"""numba's ``TargetConfig.values`` without a property call per option (a compile-time fix).

numba caches the implementations of overloaded functions per (context, argument types,
compiler flags) (``numba.core.typing.templates._OverloadMethodTemplate._get_impl`` and
friends).  The flags are a ``TargetConfig`` whose ``__hash__`` and ``__eq__`` go through
``values()``, a dict of every option (about 40) built by calling each option's property; and
its hash sorts that dict, i.e. its keys, which every instance shares, so every lookup also
compares two such dicts.  Profiled, that was 61,286 calls and 3.8 of 28 s of a cold compile
of the warp kernel (docs/performance.md, sixth round).

An option's property returns ``self._values.get(name, option.default)`` with a fixed
default (``numba.core.targetconfig._MetaTargetConfig``), so the dict is the class's defaults
updated with the values set: :func:`values` builds it that way, the same keys in the same
order with the same values.  :func:`install` puts it in place only if numba's source of both
``values`` and the metaclass that makes the properties is the one this was derived from
(``NUMBA_SOURCES``, by digest); with any other numba nothing is replaced.  Nothing here
changes what is compiled, only how fast.

Derived from numba's ``numba/core/targetconfig.py`` (numba 0.68.1), Copyright (c) 2012,
Anaconda, Inc. and others, under the BSD 2-Clause license.
"""

from __future__ import annotations

from .copyprop import known_sources

#: sha256 of the source of numba's (TargetConfig.values, _MetaTargetConfig.__init__), 0.68.1.
NUMBA_SOURCES = ("12a29dc810f6a91beed3ce8a4c2071b278e37cc9031733f0deea8849bcb78611",
                 "f2ff91c25728a971939cb983e3dd1363873e3a5ad5fdd27d0ab42188fd5e07bc")

_defaults: dict = {}  # TargetConfig subclass -> {option name: default}, in option order
_installed = None
original = None


def values(self):
    """Returns a dict of all the values (numba's ``TargetConfig.values``, built from the
    class's defaults and the options set)."""
    cls = type(self)
    d = _defaults.get(cls)
    if d is None:
        d = _defaults[cls] = {k: opt.default for k, opt in cls.options.items()}
    d = dict(d)
    d.update(self._values)
    return d


def install() -> bool:
    """Replace numba's ``TargetConfig.values`` if numba's sources are the known ones; returns
    whether it is replaced.  Idempotent."""
    global _installed, original
    if _installed is not None:
        return _installed
    from numba.core import targetconfig

    original = targetconfig.TargetConfig.values
    replaced = known_sources((original, targetconfig._MetaTargetConfig.__init__), NUMBA_SOURCES)
    if replaced:
        targetconfig.TargetConfig.values = values
    _installed = replaced
    return replaced
