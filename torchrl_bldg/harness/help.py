"""``--help`` of a recipe: its docstring, the options, and every key of its composed config with its value
and comment (the YAML's comment where the YAML sets the key, else the schema field's)."""

from __future__ import annotations

import dataclasses
import inspect
import io
import itertools
import re
import textwrap
import tokenize
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from .config import compose_config


def field_comments(cls: type) -> dict[str, str]:
    """The comment of each field of the dataclass ``cls`` (its bases' fields too) in its source: the
    comment lines just above the field and the comments on its own (possibly wrapped) lines, joined."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        try:
            src = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # object, a class without a source file
            continue
        above: list[str] = []
        own: list[str] = []
        level, body_col, first, name = 0, None, None, None
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            kind = tok.type
            if kind == tokenize.INDENT:
                level += 1
                body_col = tok.end[1] if body_col is None else body_col
            elif kind == tokenize.DEDENT:
                level -= 1
            elif kind == tokenize.COMMENT:
                text = tok.string.lstrip("#").strip()
                if text.startswith(("noqa", "type:")):
                    continue
                if name is not None:
                    own.append(text)
                elif first is None and 0 < tok.start[1] == (body_col or tok.start[1]):  # at the body's indent
                    above.append(text)
            elif kind == tokenize.NL:
                if first is None and not tok.line.strip():
                    above = []  # a blank line ends a comment block
            elif kind == tokenize.NEWLINE:
                if name is not None:
                    out[name] = " ".join(above + own)
                above, own, first, name = [], [], None, None
            elif kind not in (tokenize.ENCODING, tokenize.ENDMARKER):
                if first is None:
                    first = tok
                elif name is None and level == 1 and first.type == tokenize.NAME and tok.string == ":":
                    name = first.string if tok.start == first.end else None
    return out


def _yaml_comments(text: str) -> dict[str, str]:
    """``{"section.key": comment}`` of each ``key: value  # comment`` line of a recipe YAML (a comment
    line indented past its key's continues the key's comment)."""
    out: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    last: tuple[int, str] | None = None
    for line in text.splitlines():
        m = re.match(r"( *)([A-Za-z_][\w-]*):(?:\s|$)(.*)", line)
        if m:
            indent = len(m.group(1))
            while stack and stack[-1][0] >= indent:
                stack.pop()
            stack.append((indent, m.group(2)))
            last = (indent, ".".join(k for _, k in stack))
            c = re.search(r"(?:^|\s)#\s?(.*)", m.group(3))
            if c:
                out[last[1]] = c.group(1).strip()
        elif line.lstrip().startswith("#") and last and last[1] in out and len(line) - len(line.lstrip()) > last[0] + 2:
            out[last[1]] += " " + line.strip().lstrip("#").strip()
        elif line.strip():
            last = None
    return out


def _flow(value: Any) -> str:
    """A value as one YAML flow-style line."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1_000_000, sort_keys=False).strip()
    return text[: -len("...")].strip() if text.endswith("\n...") else text


def _summary(cls: type) -> str:
    """The first sentence of a dataclass's own docstring (not the signature ``dataclass`` writes), plain."""
    doc = cls.__dict__.get("__doc__") or ""
    if not doc or doc.startswith(f"{cls.__name__}("):
        return ""
    first = " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())
    return re.sub(r":\w+:`([^`]*)`|``([^`]*)``", lambda m: m.group(1) or m.group(2), first).rstrip(".")


def _key_lines(node: Any, notes: Mapping[str, str], prefix: str = "", depth: int = 0) -> list[str]:
    """``key: value  # comment`` lines of a composed config, sections nested as in YAML; the comment is
    the YAML's where it sets the key (``notes``), else the schema field's (:func:`field_comments`)."""
    from omegaconf import OmegaConf

    cls = OmegaConf.get_type(node)
    comments = field_comments(cls) if dataclasses.is_dataclass(cls) else {}
    plain = OmegaConf.to_container(node, resolve=False)
    lines: list[str] = []
    for key, value in plain.items():
        full, sub = f"{prefix}{key}", OmegaConf.get_type(node, key)
        section = isinstance(value, dict) and dataclasses.is_dataclass(sub)
        note = notes.get(full) or comments.get(key) or (_summary(sub) if section else "")
        head = "  " * depth + f"{key}:" + ("" if section else f" {_flow(value)}")
        if section and depth == 0:
            lines.append("")
        lines.append(f"{head:<26}  # {note}" if note else head)
        if section:
            lines += _key_lines(node[key], notes, f"{full}.", depth + 1)
    return lines


def help_text(description: str, path: Path, prog: str) -> str:
    """``--help``: the recipe's docstring, the options, and every config key with its default (the
    composed config: schema + YAML) and comment (the YAML's where it sets the key, else the schema's)."""
    path = Path(path)
    text = path.read_text()
    header = "".join(itertools.takewhile(lambda line: line.startswith("#"), text.splitlines(keepends=True)))
    keys = "\n".join(_key_lines(compose_config(path), _yaml_comments(text)))
    return (
        f"{description.strip()}\n\n"
        f"usage: python {prog} [--resume RUN_DIR] [--no-progress] [-m] [--cfg job] [--debug] [key=value ...]\n\n"
        "options:\n  -h, --help        this help\n"
        "  --resume RUN_DIR  continue the run in RUN_DIR from its newest valid checkpoint\n"
        "  --no-progress     no progress bar\n"
        "  -m, --multirun    sweep: key=a,b,c runs one job per value (one run folder each)\n"
        "  --cfg job         print the resolved config and exit\n"
        "  --debug           tracebacks instead of one-line errors\n\n"
        f"config keys ({path}; override with section.key=value):\n{header}\n{keys}\n"
    )
