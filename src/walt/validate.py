"""The typed schema of walt's configuration: one dataclass per config section, checked once at start-up.

A section's schema is a dataclass whose annotations say what each key may hold and whose field metadata
say its bounds (:func:`count`, :func:`positive`, :func:`nonneg`, :func:`matching`, :func:`class_path`);
its ``__post_init__`` holds the rules that tie its fields together. :func:`problems` checks a plain
mapping against a schema and returns every problem as a one-line message naming the full dotted key:

1. a key the schema does not declare (Hydra lets ``+key=value`` add any), with the nearest valid key,
   or the reason a key is refused (a schema's ``refused`` class attribute: ``{key: reason}``);
2. each value against its field's annotation: ``bool`` (strictly), ``int`` (not a bool), ``float`` (an
   int or a float, not a bool), ``str``, ``Literal[...]``, ``X | None``, ``tuple[int, int]`` /
   ``tuple[int, ...]`` (integer tuples hold positive integers), ``list[X]``, ``dict[K, X]``, a nested
   dataclass, a union of dataclasses told apart by their ``kind: Literal[...]``, :data:`Plugin`, ``Any``;
3. then the bounds in the field's metadata;
4. then, only where every field is fine, the dataclass is built, so that its ``__post_init__`` runs: a
   ``ValueError``/``TypeError`` becomes ``"<section>: <message>"``, or ``"<section>.<message>"`` where
   the message starts with one of its fields (``"lr=0: must be > 0"`` -> ``planner.optim.lr=0: ...``).

A :data:`Plugin` section is a mapping with a ``_target_`` (the class a stage builds) and its settings,
checked by the class's ``config_class`` (a dataclass of its settings) or, for a class without one, by
its constructor's keyword parameters. Values a stage fills in from the data are given as
:class:`Filled` values, keyed by the section's dotted key; the config may not set those.

The section schemas of walt's apps are in ``walt.schema`` (:data:`walt.schema.ROOTS`);
``walt.stages.preflight`` checks a composed config against them and adds the rules that span sections.
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import inspect
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass
from typing import Any, Literal

from walt.utils.choices import choice_hint

# ------------------------------------------------------------------------------------------- plug-ins


class Plugin:
    """Annotation of a plug-in section: ``{_target_: package.module.Class, <its settings>}``."""


@dataclass(frozen=True)
class Filled:
    """What a stage passes a section's class besides the section (from the data), so that its checks
    can run at start-up; ``note`` is added to the section's name in the messages its ``__post_init__`` raises."""

    values: Mapping[str, Any]
    note: str | None = None


HYDRA_KEYS = frozenset({"_target_", "_args_", "_partial_", "_recursive_", "_convert_"})
UNRESOLVED = type("Unresolved", (), {"__repr__": lambda self: "<unresolved>"})()  # its problem is reported


# ------------------------------------------------------------------------------------------- the validator


def problems(prefix: str, schema: type, values: Any, filled: Mapping[str, Filled] | None = None) -> list[str]:
    """Every problem of ``values`` (a plain mapping) as the section ``prefix`` of type ``schema``."""
    return _dataclass(prefix, schema, values, filled or {})[0]


def value_problems(key: str, value: Any, hint: Any, filled: Mapping[str, Filled] | None = None) -> list[str]:
    """Every problem of one value at ``key`` against the annotation ``hint``."""
    return _check(key, value, hint, {}, filled or {})[0]


def plugin_problems(key: str, values: Any, filled: Mapping[str, Filled] | None = None) -> list[str]:
    """Every problem of a plug-in section ``{_target_: ..., <settings>}`` at ``key``."""
    return _plugin(key, values, filled or {})[0]


def hints(schema: type) -> dict[str, Any]:
    """A dataclass's resolved field annotations."""
    return typing.get_type_hints(schema)


def load_class(path: str) -> type:
    """The class (or other attribute) a dotted path names; ImportError/AttributeError where there is none."""
    parts, missing = str(path).split("."), None
    for i in range(len(parts) - 1, 0, -1):
        name = ".".join(parts[:i])
        try:
            obj = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name and (name == e.name or name.startswith(e.name + ".")):
                missing = missing or e
                continue  # this prefix is not a module: the class may be nested one level up
            raise
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            if missing is not None and i < len(parts) - 1:  # ``pkg.missing_module.Class``
                raise missing from None
            raise
        return obj
    raise missing or ImportError(f"no module named {parts[0]!r}")


def config_class(cls: type) -> type | None:
    """The dataclass of a plug-in class's settings (its ``config_class``), or ``None``."""
    schema = getattr(cls, "config_class", None)
    return schema if dataclasses.is_dataclass(schema) else None


def _join(prefix: str, key: Any) -> str:
    return f"{prefix}.{key}" if prefix else str(key)


def _show(value: Any) -> str:
    return repr(value)


def _names(schema: type) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(schema) if f.init}


def unknown_problems(prefix: str, keys, valid, refused: Mapping[str, str] | None = None) -> list[str]:
    """A problem for each of ``keys`` not in ``valid``: the reason it is refused, or the nearest valid key."""
    valid, refused, out = [str(v) for v in valid], refused or {}, []
    for key in keys:
        if str(key) in valid:
            continue
        full = _join(prefix, key)
        if key in refused:
            out.append(f"{full}: refused: {refused[key]}")
            continue
        near = difflib.get_close_matches(str(key), valid, n=1, cutoff=0.5)
        hint = f"did you mean {_join(prefix, near[0])}?" if near else f"its settings: {', '.join(sorted(valid))}"
        hint = choice_hint(full) or hint
        out.append(f"{full}: not a setting of {prefix or 'the config'} ({hint})")
    return out


def _dataclass(prefix: str, schema: type, values: Any, filled: Mapping[str, Filled]) -> tuple[list[str], Any]:
    """``(problems, the built dataclass or None)``."""
    if values is UNRESOLVED:
        return [], None
    if not isinstance(values, Mapping):
        return [f"{prefix}={_show(values)}: expected a mapping of settings"], None
    fields, types_ = _names(schema), hints(schema)
    given = filled.get(prefix)
    given_values = {k: v for k, v in (given.values if given else {}).items() if k in fields}
    refused = getattr(schema, "refused", None)
    found = unknown_problems(prefix, values, fields, refused if isinstance(refused, Mapping) else None)
    found += [
        f"{_join(prefix, k)}: set by the stage from the data, not a setting of {prefix}"
        for k in given_values
        if k in values
    ]
    ok, built = not found, {}
    for name, f in fields.items():
        if name in given_values:
            continue
        if name not in values:
            if f.default is MISSING and f.default_factory is MISSING:
                found.append(f"{_join(prefix, name)}: missing")
            continue
        sub, value, fine = _check(_join(prefix, name), values[name], types_[name], f.metadata, filled)
        found += sub
        ok = ok and fine
        built[name] = value
    if not ok or found:
        return found, None
    try:
        return [], schema(**built, **given_values)
    except (ValueError, TypeError, ArithmeticError) as e:
        message = f"{e} (is a count 0?)" if isinstance(e, ZeroDivisionError) else str(e)
        return [_post_init_problem(prefix, fields, message, given.note if given else None)], None


def _post_init_problem(prefix: str, fields, message: str, note: str | None) -> str:
    lead = re.match(r"([A-Za-z_]\w*)(?:\.\w+)*=", message)
    if lead and prefix:
        head, _, last = prefix.rpartition(".")
        if lead.group(1) in fields:
            return f"{prefix}.{message}"
        if lead.group(1) == last:  # a nested section's message naming itself (``predictor.heads=0``)
            return f"{head}.{message}" if head else message
    where = f"{prefix} ({note})" if note else prefix
    return f"{where}: {message}" if where else message


def _bound_text(meta: Mapping) -> str:
    if "ge" in meta:
        return f" >= {meta['ge']:g}"
    if "gt" in meta:
        return f" > {meta['gt']:g}"
    return ""


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _describe(hint: Any) -> str:
    origin = typing.get_origin(hint)
    if hint is type(None):
        return "null"
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(map(str, typing.get_args(hint)))
    if origin in (list, tuple, Sequence) or hint in (list, tuple):
        return "a list"
    if origin in (dict, Mapping) or hint in (dict, Mapping) or dataclasses.is_dataclass(hint) or hint is Plugin:
        return "a mapping"
    return getattr(hint, "__name__", str(hint))


def _either(words: list[str]) -> str:
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " or " + words[-1]


def _check(key: str, value: Any, hint: Any, meta: Mapping, filled: Mapping[str, Filled]) -> tuple[list[str], Any, bool]:
    """``(problems, the value as the annotation has it, whether it is fine)`` for one value."""
    if value is UNRESOLVED:
        return [], value, False
    if isinstance(value, str) and value == "???":
        return [f"{key}: no value (???): give one, e.g. {key}=<value>"], value, False
    found, built = _type(key, value, hint, meta, filled)
    if found is None:  # unresolved somewhere inside
        return [], value, False
    if found:
        return found, value, False
    found = _bounds(key, built, meta)
    return found, built, not found


def _type(key, value, hint, meta, filled) -> tuple[list[str] | None, Any]:  # noqa: C901 (one branch per kind)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any or hint is object:
        return [], value
    if hint is Plugin:
        found, built, ok = _plugin(key, value, filled)
        return (found if found or ok else None), built
    if origin is Literal:
        if any(type(value) is type(a) and value == a for a in args):
            return [], value
        return [f"{key}={_show(value)}: expected one of {', '.join(map(str, args))}"], value
    if origin in (typing.Union, types.UnionType):
        return _union(key, value, args, meta, filled)
    if hint is type(None):
        return ([] if value is None else [f"{key}={_show(value)}: expected null"]), value
    if hint is bool:
        return ([] if isinstance(value, bool) else [f"{key}={_show(value)}: expected true or false"]), value
    if hint is int:
        return ([] if _is_int(value) else [f"{key}={_show(value)}: expected an integer{_bound_text(meta)}"]), value
    if hint is float:
        return ([] if _is_number(value) else [f"{key}={_show(value)}: expected a number"]), value
    if hint is str:
        if isinstance(value, str):
            return [], value
        expected = meta.get("expected") or "a string"
        quote = f" (quote it: {key}='{value}')" if isinstance(value, int | float) and "expected" not in meta else ""
        return [f"{key}={_show(value)}: expected {expected}{quote}"], value
    if origin is tuple or hint is tuple:
        return _tuple(key, value, args)
    if origin in (list, Sequence) or hint in (list, Sequence):
        if not isinstance(value, list | tuple):
            return [f"{key}={_show(value)}: expected a list"], value
        elem = args[0] if args else Any
        results = [_check(f"{key}[{i}]", v, elem, {}, filled) for i, v in enumerate(value)]
        found = [p for r in results for p in r[0]]
        if not found and not all(r[2] for r in results):
            return None, value
        return found, [r[1] for r in results]
    if origin in (dict, Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            return [f"{key}={_show(value)}: expected a mapping"], value
        kt, vt = args if args else (Any, Any)
        found = []
        if typing.get_origin(kt) is Literal:
            found += unknown_problems(key, value, typing.get_args(kt))
            value = {k: v for k, v in value.items() if k in typing.get_args(kt)}
        results = {k: _check(_join(key, k), v, vt, {}, filled) for k, v in value.items()}
        found += [p for r in results.values() for p in r[0]]
        if not found and not all(r[2] for r in results.values()):
            return None, value
        return found, {k: r[1] for k, r in results.items()}
    if dataclasses.is_dataclass(hint):
        found, built = _dataclass(key, hint, value, filled)
        return (found if found or built is not None else None), built
    return [], value  # an annotation this checker does not read: any value


def _union(key, value, args, meta, filled):
    members = [a for a in args if a is not type(None)]
    if value is None and len(members) < len(args):
        return [], None
    kinds = _kinds(members)
    if kinds is not None:  # tagged: each member has a different ``kind``
        kind = value.get("kind") if isinstance(value, Mapping) else None
        if kind not in kinds:
            return [f"{_join(key, 'kind')}={_show(kind)}: expected one of {', '.join(map(str, kinds))}"], value
        return _type(key, value, kinds[kind], meta, filled)
    if len(members) == 1:
        return _type(key, value, members[0], meta, filled)
    for member in members:
        found, built = _type(key, value, member, meta, filled)
        if found == []:
            return [], built
    words = [_describe(m) for m in args]
    return [f"{key}={_show(value)}: expected {_either(list(dict.fromkeys(words)))}"], value


def _kinds(members) -> dict | None:
    if len(members) < 2 or not all(dataclasses.is_dataclass(m) for m in members):
        return None
    kinds = {}
    for m in members:
        kind = hints(m).get("kind")
        if typing.get_origin(kind) is not Literal or len(typing.get_args(kind)) != 1:
            return None
        kinds[typing.get_args(kind)[0]] = m
    return kinds


def _tuple(key, value, args):
    elem = args[0] if args else Any
    n = None if not args or Ellipsis in args else len(args)
    integers = elem is int
    what = "positive integers" if integers else "numbers" if elem is float else "values"
    seq = value if isinstance(value, list | tuple) else None
    if seq is None or (integers and not all(_is_int(v) and v >= 1 for v in seq)):
        return [f"{key}={_show(value)}: expected a list of {what}"], value
    if elem is float and not all(_is_number(v) for v in seq):
        return [f"{key}={_show(value)}: expected a list of {what}"], value
    if n is not None and len(seq) != n:
        return [f"{key}={_show(list(seq))}: expected {n} {what}"], value
    return [], tuple(seq)


def _bounds(key: str, value: Any, meta: Mapping) -> list[str]:
    if _is_number(value):
        if "ge" in meta and value < meta["ge"]:
            return [f"{key}={value}: must be >= {meta['ge']:g}"]
        if "gt" in meta and not value > meta["gt"]:
            return [f"{key}={value}: must be > {meta['gt']:g}"]
    if isinstance(value, str):
        if "pattern" in meta and not re.fullmatch(meta["pattern"], value):
            return [f"{key}={_show(value)}: expected {meta['expected']}"]
        if meta.get("importable"):
            try:
                load_class(value)
            except Exception as e:  # noqa: BLE001 (whatever stops the import is the problem)
                return [f"{key}={_show(value)}: cannot import it ({_first_line(e)})"]
    return []


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _plugin(key: str, value: Any, filled: Mapping[str, Filled]) -> tuple[list[str], Any, bool]:
    if value is UNRESOLVED:
        return [], value, False
    if not isinstance(value, Mapping) or "_target_" not in value:
        return [f"{key}={_show(value)}: expected a mapping with a _target_ (the class) and its settings"], value, False
    target = value["_target_"]
    if target is UNRESOLVED:
        return [], value, False
    try:
        cls = load_class(str(target))
    except Exception as e:  # noqa: BLE001
        return [f"{key}._target_={_show(target)}: cannot import it ({_first_line(e)})"], value, False
    settings = {k: v for k, v in value.items() if k not in HYDRA_KEYS}
    schema = config_class(cls)
    if schema is not None:
        found, built = _dataclass(key, schema, settings, filled)
        return found, value, not found and built is not None
    found = _signature_problems(key, cls, settings, filled)
    return found, value, not found


def _signature_problems(key: str, cls: type, settings: Mapping, filled) -> list[str]:
    """A class without ``config_class``: its constructor's keyword parameters and their annotations."""
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError):
        return []
    keywords = [n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    found = []
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        found += unknown_problems(key, settings, keywords)
    try:
        annotations = typing.get_type_hints(cls.__init__)
    except Exception:  # noqa: BLE001 (annotations this checker cannot resolve: names only)
        annotations = {}
    for name, value in settings.items():
        if name in keywords and name in annotations:
            found += _check(_join(key, name), value, annotations[name], {}, filled)[0]
    return found


# ---------------------------------------------------------------------------------- OmegaConf -> plain values


def resolved(node: Any, prefix: str = "", skip: Sequence[str] = ()) -> tuple[Any, list[str]]:
    """``node`` (a DictConfig/ListConfig) as plain containers, every interpolation resolved, and a
    problem for each value that does not resolve (its place holds :data:`UNRESOLVED`); ``???`` stays
    ``"???"``; the top-level keys in ``skip`` are left as they are."""
    found: list[str] = []
    return _plain(node, prefix, found, set(skip)), found


def _plain(node, prefix, found, skip=frozenset()):
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if not isinstance(node, DictConfig | ListConfig):
        return node
    if not skip:
        try:
            return OmegaConf.to_container(node, resolve=True, throw_on_missing=False)
        except Exception:  # noqa: BLE001 (some value does not resolve: find which, key by key)
            pass
    if node._is_none():
        return None
    keys = list(node.keys()) if isinstance(node, DictConfig) else list(range(len(node)))
    out = {} if isinstance(node, DictConfig) else []
    for k in keys:
        key = _join(prefix, k) if isinstance(node, DictConfig) else f"{prefix}[{k}]"
        if k in skip:
            value = node._get_node(k)
        elif OmegaConf.is_missing(node, k):
            value = "???"
        else:
            try:
                value = _plain(node[k], key, found)
            except Exception as e:  # noqa: BLE001 (a resolver's error is the problem)
                message = _resolution_message(e)
                outside_run = message == "HydraConfig was not set"  # composed outside a run: no run folder
                if not outside_run and not any(p.endswith(f": {message}") for p in found):  # one line per cause
                    found.append(f"{key}: {message}")
                value = UNRESOLVED
        if isinstance(out, dict):
            out[k] = value
        else:
            out.append(value)
    return out


def _resolution_message(e: BaseException) -> str:
    text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return re.sub(r"^\w+ raised while resolving interpolation: ", "", text)
