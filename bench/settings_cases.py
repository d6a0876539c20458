"""The settings campaign's cases, generated from the configuration's own model (`viewplan.config.PlanConfig`).

Every field of every section is reached, nested tables (``[robot.turntable]``) and lists of
tables (``[[robot.keep_out]]``) included: non-finite (``nan``, ``inf``, ``-inf``), negative,
zero and huge numbers, a wrong type, a wrong length (lists), and an unknown key in every
section, each alone; then a seeded sample of combinations of two or three of them.  A
``[robot]`` case names an arm (``model = "ur5e"``), since the section's settings matter only
with one, and a turntable or keep-out case has a valid table of its own to change.

Each case says what the schema expects of it, read from the field's declared kind and bounds
(not by asking the validator): ``refused`` (non-finite, wrong type, wrong length, unknown
key, a number outside its bounds) or ``valid`` (a number inside them: a rule across fields may
still refuse it, in one line).  `bench.fuzz` runs every case through ``viewplan config
--check`` and a seeded slice of the refused ones through ``viewplan plan``.
"""

from __future__ import annotations

import random
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel

from viewplan.config import PlanConfig, toml_value

__all__ = ["SettingCase", "Leaf", "KINDS", "leaves", "single_cases", "build_setting_cases", "dump_tree"]

#: kinds of case; ``combination`` joins two or three single cases of different fields
KINDS = ("non_finite", "negative", "zero", "huge", "wrong_type", "wrong_length", "unknown_key", "combination")
#: a value no setting allows (``huge`` for a number: above any sensible bound, still a valid TOML number)
HUGE_FLOAT, HUGE_INT = 1e300, 2**62
#: a valid example of each list-of-tables item whose fields have no defaults
EXAMPLES: dict[str, dict] = {
    "BoxConfig": {"min_mm": [-2000.0, -2000.0, -900.0], "max_mm": [-1900.0, -1900.0, -800.0], "name": "fuzz box"},
}
#: what a section needs for its settings to be used: a ``[robot]`` setting matters only with an arm
SECTION_BASES: dict[str, dict] = {"robot": {"model": "ur5e"}}


@dataclass(frozen=True)
class Leaf:
    """One setting: its TOML path (a list item's index as an int), field info and the tree it sits in."""

    path: tuple
    info: Any
    base: dict

    @property
    def name(self) -> str:
        return ".".join(str(p) for p in self.path)


@dataclass(frozen=True)
class SettingCase:
    """One generated configuration file and what the schema expects of it (``refused`` or ``valid``)."""

    name: str
    kind: str
    settings: tuple[str, ...]
    detail: str
    text: bytes
    expect: str


def _types(annotation: Any) -> list[Any]:
    """The members of a union (``float | None`` -> float, None); any other annotation alone."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return list(typing.get_args(annotation))
    return [annotation]


def _model_of(annotation: Any) -> tuple[type[BaseModel] | None, bool]:
    """(section model, as a list of tables) if the annotation holds one, else (None, False)."""
    for t in _types(annotation):
        if isinstance(t, type) and issubclass(t, BaseModel):
            return t, False
        if typing.get_origin(t) is tuple:
            args = typing.get_args(t)
            if len(args) == 2 and args[1] is Ellipsis and isinstance(args[0], type) and issubclass(args[0], BaseModel):
                return args[0], True
    return None, False


def _set(tree: dict, path: tuple, value: Any) -> None:
    node: Any = tree
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


def _copy(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _copy(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_copy(v) for v in tree]
    return tree


def leaves(model: type[BaseModel] = PlanConfig, path: tuple = (), base: dict | None = None) -> list[Leaf]:
    """Every setting of ``model``, sections and lists of tables opened, each with the tree it needs."""
    base = {} if base is None else base
    out: list[Leaf] = []
    if path and path[0] in SECTION_BASES and len(path) == 1:
        base = _copy(base)
        base.setdefault(path[0], {}).update(SECTION_BASES[path[0]])
    for name, info in model.model_fields.items():
        sub, listed = _model_of(info.annotation)
        here = path + (name,)
        if sub is None:
            out.append(Leaf(here, info, base))
            continue
        tree = _copy(base)
        node = tree
        for k in path:
            node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
        if listed:
            node[name] = [dict(EXAMPLES.get(sub.__name__, {}))]
            out.append(Leaf(here, info, base))  # the list itself (wrong type, wrong length)
            if sub.__name__ in EXAMPLES:
                out += leaves(sub, here + (0,), tree)
        else:
            node.setdefault(name, {})
            out += leaves(sub, here, tree)
    return out


def _unwrap(t: Any) -> tuple[Any, tuple]:
    """(type, its bounds) of an annotation: ``Annotated[float, Interval(...)]`` -> (float, (Interval,)); any other alone."""
    if typing.get_origin(t) is typing.Annotated:
        args = typing.get_args(t)
        return args[0], tuple(args[1:])
    return t, ()


def _numeric(t: Any) -> type | None:
    base = _unwrap(t)[0]
    return base if base in (int, float) else None


def _bounds_allow(metadata: Any, value: float) -> bool:
    """Whether ``value`` is inside the declared bounds (gt, ge, lt, le) of ``metadata`` (a field's, or an item type's)."""
    for m in metadata:
        for name, ok in (("gt", lambda b: value > b), ("ge", lambda b: value >= b), ("lt", lambda b: value < b),
                         ("le", lambda b: value <= b)):
            if getattr(m, name, None) is not None and not ok(getattr(m, name)):
                return False
    return True


def _tuple_shape(annotation: Any) -> tuple[Any, int | None] | None:
    """(item type, fixed length or None) of a tuple field (optional or not), else None."""
    for t in _types(annotation):
        if typing.get_origin(t) is tuple:
            args = typing.get_args(t)
            if len(args) == 2 and args[1] is Ellipsis:
                return args[0], None
            return args[0], len(args)
    return None


def _example_item(item: Any) -> Any:
    shape = _tuple_shape(item)
    if shape is not None:
        return [_example_item(shape[0]) for _ in range(shape[1] or 1)]
    if typing.get_origin(item) is Literal:
        return typing.get_args(item)[0]
    return {int: 1, float: 1.0, str: "x", bool: True}.get(item, 1.0)


def _scalar_values(leaf: Leaf, num: type) -> list[tuple[str, str, Any, str]]:
    """(kind, detail, value, expectation) of a numeric setting."""
    cases = [("non_finite", text, v, "refused") for text, v in (("nan", float("nan")), ("inf", float("inf")),
                                                               ("-inf", -float("inf")))]
    for kind, v in (("negative", num(-1)), ("zero", num(0)), ("huge", HUGE_FLOAT if num is float else HUGE_INT)):
        # every number has an upper bound (`viewplan._strict`): a huge one is refused, whatever its field declares
        cases.append((kind, repr(v), v, "refused" if kind == "huge" or not _bounds_allow(leaf.info.metadata, v)
                      else "valid"))
    cases.append(("wrong_type", '"text"', "text", "refused"))
    return cases


def _current(leaf: Leaf) -> Any:
    """The setting's value in its case's tree (an example table's), else its default (None: unset)."""
    node: Any = leaf.base
    try:
        for k in leaf.path:
            node = node[k]
        return node
    except (KeyError, IndexError, TypeError):
        default = leaf.info.default
        return None if default is None or repr(default) == "PydanticUndefined" else default


def _tuple_values(leaf: Leaf, item: Any, n: int | None) -> list[tuple[str, str, Any, str]]:
    """Cases of a list setting: an item non-finite, negative, zero or huge; a wrong type; a wrong length."""
    current = _current(leaf)
    example = list(current) if isinstance(current, (list, tuple)) and len(current) == (n or len(current)) and current \
        else [_example_item(item) for _ in range(n or 1)]
    cases = []
    num = _numeric(item)
    if num:
        bounds = _unwrap(item)[1]
        for kind, v in (("non_finite", float("nan")), ("non_finite", float("inf")), ("negative", num(-1)),
                        ("zero", num(0)), ("huge", HUGE_FLOAT if num is float else HUGE_INT)):
            value = example[:-1] + [v]
            refused = kind in ("non_finite", "huge") or not _bounds_allow(bounds, v)
            cases.append((kind, f"last item {toml_value(v, non_finite=True)}", value, "refused" if refused else "valid"))
    elif _tuple_shape(item) is not None:
        inner = _example_item(item)
        cases.append(("non_finite", "an inner item nan", [inner[:-1] + [float("nan")]], "refused"))
        cases.append(("wrong_length", "an inner list one item longer", [inner + inner[:1]], "refused"))
    cases.append(("wrong_type", '"text"', "text", "refused"))
    if n is not None:
        cases.append(("wrong_length", f"{n - 1} items", example[:-1], "refused"))
        cases.append(("wrong_length", f"{n + 1} items", example + example[:1], "refused"))
    elif any(getattr(m, "min_length", None) for m in leaf.info.metadata):
        cases.append(("wrong_length", "no item", [], "refused"))
    return cases


def single_cases(leaf: Leaf) -> list[tuple[str, str, Any, str]]:
    """(kind, detail, value, expectation) of every single-setting case of one leaf."""
    types = [t for t in _types(leaf.info.annotation) if t is not type(None)]
    shape = _tuple_shape(leaf.info.annotation)
    if shape is not None:
        if _model_of(shape[0])[0] is not None:  # a list of tables: the list itself
            return [("wrong_type", '"text"', "text", "refused"), ("wrong_type", "a list of numbers", [1, 2], "refused")]
        return _tuple_values(leaf, *shape)
    num = next((t for t in types if _numeric(t)), None)
    if num is not None:
        cases = _scalar_values(leaf, num)
        if any(typing.get_origin(t) is Literal for t in types):  # a number or a word ('auto')
            cases = [c for c in cases if c[0] != "wrong_type"] + [("wrong_type", '"frobnicate"', "frobnicate", "refused")]
        return cases
    if types == [bool]:
        return [("wrong_type", '"text"', "text", "refused"), ("wrong_type", "2", 2, "refused")]
    if any(typing.get_origin(t) is Literal for t in types):
        return [("wrong_type", "1", 1, "refused"), ("wrong_type", '"frobnicate"', "frobnicate", "refused")]
    return [("wrong_type", "1", 1, "refused"), ("wrong_type", "[1]", [1], "refused")]


def dump_tree(tree: dict, prefix: str = "") -> str:
    """A nested dict as TOML: scalars and lists first, then a table per dict, an array of tables per list of dicts."""
    simple = {k: v for k, v in tree.items() if not isinstance(v, dict)
              and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))}
    text = ("" if not prefix else f"[{prefix}]\n") + "".join(f"{k} = {toml_value(v, non_finite=True)}\n"
                                                           for k, v in simple.items())
    for k, v in tree.items():
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            text += dump_tree(v, name)
        elif k not in simple:
            for item in v:
                text += f"[[{name}]]\n" + "".join(f"{ik} = {toml_value(iv, non_finite=True)}\n" for ik, iv in item.items())
    return text


def _sections(model: type[BaseModel] = PlanConfig, path: tuple = ()) -> list[tuple]:
    out = [path]
    for name, info in model.model_fields.items():
        sub, listed = _model_of(info.annotation)
        if sub is not None and not listed:
            out += _sections(sub, path + (name,))
    return out


def _unknown_key_cases() -> list[SettingCase]:
    cases = []
    for section in _sections():
        tree: dict = {}
        node = tree
        for k in section:
            node = node.setdefault(k, {})
        node["frobnicate"] = 1
        name = ".".join((*section, "frobnicate"))
        cases.append(SettingCase(f"unknown_key-{name}", "unknown_key", (name,), f"{name} = 1", dump_tree(tree).encode(),
                                 "refused"))
    return cases


def build_setting_cases(*, seed: int = 0, combinations: int = 40) -> list[SettingCase]:
    """Every single-setting case of every leaf, an unknown key in every section, and ``combinations``
    seeded combinations of two or three single cases of different settings (same seed, same bytes)."""
    singles: list[SettingCase] = []
    for leaf in leaves():
        for i, (kind, detail, value, expect) in enumerate(single_cases(leaf)):
            tree = _copy(leaf.base)
            node: Any = tree
            for k in leaf.path[:-1]:
                node = node.setdefault(k, {}) if isinstance(node, dict) else node[k]
            node[leaf.path[-1]] = value
            singles.append(SettingCase(f"{kind}-{leaf.name}-{i}", kind, (leaf.name,), f"{leaf.name} = {detail}",
                                       dump_tree(tree).encode(), expect))
    singles += _unknown_key_cases()
    rng = random.Random(f"settings:{seed}")
    by_leaf = {c.settings[0]: [] for c in singles if c.kind != "unknown_key"}
    for c in singles:
        if c.kind != "unknown_key":
            by_leaf[c.settings[0]].append(c)
    combos = []
    names = sorted(by_leaf)
    for j in range(combinations):
        picked = [rng.choice(by_leaf[n]) for n in rng.sample(names, k=rng.choice((2, 3)))]
        combos.append(_combine(j, picked))
    return singles + combos


def _combine(j: int, picked: list[SettingCase]) -> SettingCase:
    """One file holding every picked case's setting (their trees merged)."""
    import tomllib

    tree: dict = {}
    for c in picked:
        _merge(tree, tomllib.loads(c.text.decode()))
    expect = "refused" if any(c.expect == "refused" for c in picked) else "valid"
    return SettingCase(f"combination-{j}", "combination", tuple(c.settings[0] for c in picked),
                       "; ".join(c.detail for c in picked), dump_tree(tree).encode(), expect)


def _merge(into: dict, tree: dict) -> None:
    for k, v in tree.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v) and isinstance(into.get(k), list):
            for a, b in zip(into[k], v):
                _merge(a, b)
        else:
            into[k] = v
