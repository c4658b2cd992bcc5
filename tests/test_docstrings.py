"""Every parameter of the user API is documented (python-control's docstring test as the model).

For each name of ``msmpc.__all__`` that is a function or a class (its constructor, and every
public method the class defines): every parameter of the signature must appear in the
numpydoc ``Parameters`` section (or, for a dataclass's fields, ``Attributes``) — a new
keyword without its line fails here.
"""

from __future__ import annotations

import inspect
import re

import pytest

import msmpc

SECTION = re.compile(r"^(Parameters|Other Parameters|Attributes)\n-{3,}\n", re.M)


def documented(doc: str) -> set[str]:
    """Names given in the docstring's Parameters / Attributes sections (``a, b : type``)."""
    names: set[str] = set()
    doc = inspect.cleandoc(doc or "")
    for match in SECTION.finditer(doc):
        for line in doc[match.end() :].splitlines():
            if line and not line.startswith(" "):
                if re.match(r"^[A-Z][a-z]+( [A-Z]?[a-z]+)?$", line):
                    break  # the next section's title
                for name in line.split(" : ")[0].split(","):
                    names.add(name.strip().lstrip("*"))
    return names


def _user_api() -> list[tuple[str, object]]:
    out = []
    for name in msmpc.__all__:
        obj = getattr(msmpc, name)
        if inspect.isclass(obj) and issubclass(obj, BaseException):
            continue
        if inspect.isclass(obj) or inspect.isfunction(obj):
            out.append((name, obj))
        if inspect.isclass(obj):
            out += [(f"{name}.{m}", f) for m, f in vars(obj).items()
                    if inspect.isfunction(f) and not m.startswith("_")]  # fmt: skip
    return out


@pytest.mark.parametrize("name, obj", _user_api(), ids=[n for n, _ in _user_api()])
def test_every_parameter_of_the_user_api_is_documented(name, obj):
    params = [p for p in inspect.signature(obj).parameters if p not in ("self", "cls")]
    doc = obj.__doc__ or ""
    if inspect.isclass(obj) and "__init__" in vars(obj) and obj.__init__.__doc__:
        doc += "\n" + obj.__init__.__doc__
    missing = [p for p in params if p not in documented(doc)]
    assert not missing, f"msmpc.{name}: document {missing} in its Parameters section"


def test_the_parser_reads_grouped_and_starred_names():
    doc = """Summary.

    Parameters
    ----------
    a, b : int
        Two.
    **options
        More.

    Returns
    -------
    c : int
    """
    assert documented(doc) == {"a", "b", "options"}
