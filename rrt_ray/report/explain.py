"""`rrt-ray explain [SECTION[.FIELD]]`: every config field's type, default, allowed values and doc string.

Everything is read from the pydantic models in `rrt_ray/config.py` (the doc string under each field is its
description, `use_attribute_docstrings`), so the reference cannot drift from what a config accepts.
Cross-field rules (`config._check_cross_fields`) are not per field and are not listed here.
"""

from __future__ import annotations

import textwrap
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from annotated_types import Ge, Gt, Le, Lt, MaxLen, MinLen
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from rrt_ray.config import Config, ConfigError

BEGIN, END = "<!-- begin: rrt-ray explain --markdown -->", "<!-- end: rrt-ray explain --markdown -->"
"""the lines around the generated field reference in docs/configuration.md"""
_BOUNDS = ((Ge, "ge", ">="), (Gt, "gt", ">"), (Le, "le", "<="), (Lt, "lt", "<"))


@dataclass(frozen=True)
class FieldDoc:
    name: str  # dotted: tree.rollout_k
    type: str  # int, float or null, list of str, ...
    default: str  # as it would be written in YAML
    allowed: str  # choices and bounds; "" = any value of the type
    doc: str


def sections() -> dict[str, type[BaseModel]]:
    """Section name -> its model, in the order of `Config`."""
    return {name: field.annotation for name, field in Config.model_fields.items()}


def _yaml(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_yaml(v)}" for k, v in value.items()) + "}"
    return str(value)


def _type_name(ann: Any) -> str:
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is Literal:
        return "str" if all(isinstance(a, str) for a in args) else "choice"
    if origin is typing.Union:
        inner = [a for a in args if a is not type(None)]
        return " or ".join(_type_name(a) for a in inner) + (" or null" if len(inner) < len(args) else "")
    if origin is list:
        return f"list of {_type_name(args[0])}"
    if origin is dict:
        return f"map of {_type_name(args[0])} to {_type_name(args[1])}"
    return getattr(ann, "__name__", str(ann))


def _choices(ann: Any) -> tuple[str, tuple] | None:
    """("one of" | "each one of" | "keys one of", the Literal's values) for a Literal anywhere in ann."""
    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if origin is Literal:
        return "one of", args
    if origin is typing.Union:
        return next((c for c in map(_choices, args) if c), None)
    if origin is list and args:
        found = _choices(args[0])
        return ("each one of", found[1]) if found else None
    if origin is dict and args:
        found = _choices(args[0])
        return ("keys one of", found[1]) if found else None
    return None


def _allowed(field) -> str:
    parts = []
    found = _choices(field.annotation)
    if found:
        parts.append(f"{found[0]} {', '.join(_yaml(v) for v in found[1])}")
    for meta in field.metadata:
        for kind, attr, sign in _BOUNDS:
            if isinstance(meta, kind):
                parts.append(f"{sign} {_yaml(getattr(meta, attr))}")
        if isinstance(meta, MinLen):
            parts.append(f"at least {meta.min_length} item{'s' if meta.min_length != 1 else ''}")
        if isinstance(meta, MaxLen):
            parts.append(f"at most {meta.max_length} items")
    return "; ".join(parts)


def _default(field) -> str:
    if field.default_factory is not None:
        return _yaml(field.default_factory())
    return "(required)" if field.default is PydanticUndefined else _yaml(field.default)


def describe(section: str, name: str) -> FieldDoc:
    field = sections()[section].model_fields[name]
    doc = " ".join((field.description or "").split())  # the doc strings wrap at 120 columns: one paragraph
    return FieldDoc(f"{section}.{name}", _type_name(field.annotation), _default(field), _allowed(field), doc)


def resolve(target: str | None) -> tuple[str | None, str | None]:
    """(section, field) that `target` names, each None when not given; a ConfigError names what is allowed."""
    if not target:
        return None, None
    section, _, name = target.partition(".")
    known = sections()
    if section not in known:
        raise ConfigError(f"explain {target!r}: unknown section {section!r} (allowed: {', '.join(known)})")
    if not name:
        return section, None
    fields = known[section].model_fields
    if name not in fields:
        raise ConfigError(f"explain {target!r}: unknown field of {section} (allowed: {', '.join(fields)})")
    return section, name


def _title(section: str) -> str:
    about = sections()[section].__doc__
    return f"{section}: {about}" if about else section


def _block(doc: FieldDoc) -> list[str]:
    lines = [doc.name, f"  type:    {doc.type}", f"  default: {doc.default}"]
    lines += [f"  allowed: {doc.allowed}"] if doc.allowed else []
    lines += textwrap.wrap(doc.doc, width=100, initial_indent="  ", subsequent_indent="  ") if doc.doc else []
    return lines


def text(target: str | None = None) -> str:
    """What `rrt-ray explain [target]` prints: every section and field; one section in full; one field."""
    section, name = resolve(target)
    known = sections()
    if name is not None:
        return "\n".join(_block(describe(section, name)))
    if section is not None:
        blocks = ["\n".join(_block(describe(section, n))) for n in known[section].model_fields]
        return "\n\n".join([_title(section), *blocks])
    lines = ["config sections and their fields (rrt-ray explain SECTION for each field in full, "
             "rrt-ray explain SECTION.FIELD for one)"]
    for sec, model in known.items():
        lines += ["", _title(sec)]
        docs = [describe(sec, n) for n in model.model_fields]
        width = max(len(d.name) for d in docs) - len(sec) - 1
        lines += [f"  {d.name.split('.', 1)[1]:<{width}}  {d.type} = {d.default}" for d in docs]
    return "\n".join(lines)


def _cell(value: str) -> str:
    return value.replace("|", "\\|") if value else ""


def markdown() -> str:
    """The field reference as Markdown tables, one per section (docs/configuration.md holds this output)."""
    out = []
    for sec, model in sections().items():
        out += [f"### `{sec}`", "", (model.__doc__ or "").strip().capitalize() + ".", "",
                "| field | type | default | allowed | what |", "|---|---|---|---|---|"]
        for name in model.model_fields:
            d = describe(sec, name)
            out.append(f"| `{name}` | {_cell(d.type)} | `{_cell(d.default)}` | {_cell(d.allowed)} | {_cell(d.doc)} |")
        out.append("")
    return "\n".join(out)


def write_reference(page: str | Path) -> None:
    """Replace the block between BEGIN and END in `page` with the current `markdown()` (`make docs-config`)."""
    path = Path(page)
    text = path.read_text()
    head, begin, rest = text.partition(BEGIN)
    _, end, tail = rest.partition(END)
    if not begin or not end:
        raise ConfigError(f"{path}: needs the lines {BEGIN} and {END} around the generated reference")
    path.write_text(f"{head}{BEGIN}\n{markdown().strip()}\n{END}{tail}")


if __name__ == "__main__":  # python -m rrt_ray.report.explain docs/configuration.md
    import sys

    write_reference(sys.argv[1])
