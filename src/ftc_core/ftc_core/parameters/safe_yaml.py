"""The one YAML loader of parameter files and of what a bag's metadata holds: untrusted text, so it is
bounded before it is built. A text too long, nested too deep, or whose aliases would expand to too many
nodes (an "alias bomb") is refused in one line while it is composed, before any value is expanded; a
mapping that gives a key twice is an error (not "the last one wins"). Only plain YAML values are built
(yaml.SafeLoader): no tag makes an object."""

from __future__ import annotations

import re
from typing import Any

import yaml

MAX_CHARACTERS = 4 * 1024 * 1024      # a parameter file is a few kB, a bag's metadata record well under 1 MB
MAX_DEPTH = 32                        # ros__parameters files nest 3-4 levels
MAX_NODES = 200_000                   # scalars, lists and mappings, each alias counted as what it expands to


class UnsafeYamlError(yaml.YAMLError):
    """YAML refused before it was built (too long, too deep, too many nodes) or a duplicate key; one line."""


def _where(node_or_event) -> str:
    return _where_mark(getattr(node_or_event, "start_mark", None))


def _where_mark(mark) -> str:
    return f" at line {mark.line + 1}" if mark is not None else ""


class BoundedSafeLoader(yaml.SafeLoader):
    """SafeLoader that counts while it composes: depth, and nodes with every alias as the size of its
    anchor's node (so a few lines of nested aliases cannot stand for billions of values)."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._sizes: dict[int, int] = {}      # id(anchored node) -> nodes it expands to

    def _count(self, n: int, node) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            raise UnsafeYamlError(f"refused: more than {MAX_NODES:,} values once its aliases are expanded{_where(node)}")

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            anchored = self.anchors.get(event.anchor)
            if anchored is not None:
                self._count(self._sizes.get(id(anchored), 1), anchored)
            return super().compose_node(parent, index)
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise UnsafeYamlError(f"refused: nested deeper than {MAX_DEPTH} levels{_where(self.peek_event())}")
        before = self._nodes
        self._count(1, self.peek_event())
        node = super().compose_node(parent, index)
        self._sizes[id(node)] = self._nodes - before
        self._depth -= 1
        return node

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue                # '<<: *base' then own keys: the own ones win, as YAML says
                key = self.construct_object(key_node, deep=True)
                try:
                    duplicate = key in seen
                except TypeError:          # an unhashable key: SafeLoader says so itself
                    break
                if duplicate:
                    raise UnsafeYamlError(f"duplicate key {key!r}{_where(key_node)}")
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


class RosYamlLoader(BoundedSafeLoader):
    """YAML as rcl reads parameter files: '1e-3' is a double (PyYAML alone would make it a string)."""


RosYamlLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9_]+|[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?$"
               r"|^[-+]?\.(?:inf|Inf|INF)$|^\.(?:nan|NaN|NAN)$"),
    list("-+0123456789."),
)


def load_bounded(text: str | bytes, ros: bool = False) -> Any:
    """The value of one YAML document, within the bounds above (UnsafeYamlError otherwise); ``ros``: read
    numbers as rcl does (parameter files)."""
    if len(text) > MAX_CHARACTERS:
        raise UnsafeYamlError(f"refused: {len(text):,} characters, more than {MAX_CHARACTERS:,}")
    loader = (RosYamlLoader if ros else BoundedSafeLoader)(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def describe_yaml_error(exc: yaml.YAMLError) -> str:
    """A YAML error in one line: its problem and line, never the text it read."""
    if isinstance(exc, UnsafeYamlError):
        return str(exc)
    problem = getattr(exc, "problem", None) or type(exc).__name__
    return f"{problem}{_where_mark(getattr(exc, 'problem_mark', None))}"

