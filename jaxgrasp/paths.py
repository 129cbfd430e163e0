"""Parameter paths: a variables tree as ``{'params/fire2/squeeze/conv/kernel': leaf, ...}``, and the one rule by
which patterns select a path.

Every module that names leaves (transfer patterns, checkpoint mismatch errors, the torch key map, frozen
BatchNorms) goes through here, so a path is spelt one way everywhere: the tree's keys joined by '/',
collection first (big_vision's ``tree_flatten_with_names``).

The rule. A pattern is a Python regular expression; it selects a path when it matches, with
``re.fullmatch``, the whole path or a leading run of its '/'-separated parts: ``'fire2'`` selects
``fire2/squeeze/bn`` but not ``fire20``, ``'.*/bn'`` every BatchNorm. ``matches`` applies it to full
variables paths: against the path inside its collection ('fire2/squeeze/conv/kernel'), unless the pattern
itself begins with a collection ('batch_stats/.*'), which then reaches that collection only.
"""

from __future__ import annotations

import functools
import re
from typing import Any, Iterable, Mapping

import jax

COLLECTIONS = ("params", "batch_stats")


def key_name(key: Any) -> str:
    """The name of one step of a jax tree path (a dict key, attribute name or sequence index)."""
    return str(getattr(key, "key", getattr(key, "name", getattr(key, "idx", key))))


def flatten(tree: Mapping[str, Any]) -> dict[str, Any]:
    """``{'params/fire2/squeeze/conv/kernel': leaf, ...}`` of a nested-dict tree, in tree order."""
    leaves = jax.tree_util.tree_flatten_with_path(dict(tree))[0]
    return {"/".join(key_name(k) for k in path): leaf for path, leaf in leaves}


def unflatten(flat: Mapping[str, Any]) -> dict:
    """The nested dicts of ``flatten``'s output (keys split at '/')."""
    out: dict = {}
    for path, leaf in flat.items():
        node = out
        parts = path.split("/")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = leaf
    return out


@functools.lru_cache(maxsize=256)
def _compiled(patterns: tuple[str, ...]) -> re.Pattern | None:
    if not patterns:
        return None
    try:
        return re.compile("(?:" + "|".join(f"(?:{p})" for p in patterns) + ")(?:/.*)?")
    except re.error as exc:
        raise ValueError(f"invalid regular expression among {patterns}: {exc}") from None


def path_matched(path: str, patterns: Iterable[str]) -> bool:
    """Whether ``patterns`` select ``path``: some pattern matches the whole path or a leading run of its
    '/'-separated parts (the module docstring's rule)."""
    regex = _compiled(tuple(patterns))
    return regex is not None and regex.fullmatch(path) is not None


def matches(path: str, patterns: Iterable[str]) -> bool:
    """Whether ``patterns`` select the leaf at full variables ``path`` ('params/fire2/...'): against the path
    inside its collection, or the full path for a pattern that names a collection."""
    inner = path.partition("/")[2]
    prefixes = tuple(c + "/" for c in COLLECTIONS)
    return any(path_matched(path if p.startswith(prefixes) else inner, (p,)) for p in patterns)
