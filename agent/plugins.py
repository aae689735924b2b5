"""User code a scenario names by path: ``control.law = "package.module:Name"``,
``environment.density = "package.module:name"``.

A path is imported as ``python -m`` would import it: from the installed packages, with the
working directory on the path (so a module beside the scenario works when the command is run
from there, in every process a run starts, since they inherit the working directory). Every
problem is a ``ValueError`` whose one-line message names the key and the path.
"""

from __future__ import annotations

import importlib
import os
import re
import sys

# module.path:attribute, both parts Python identifiers (dotted on the left, maybe on the right)
_PATH = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def is_path(text: str) -> bool:
    """Whether ``text`` has the shape of ``package.module:Name``."""
    return bool(_PATH.fullmatch(text))


def one_line(exc: BaseException) -> str:
    """An exception as ``Type: message`` on one line (the first line of the message)."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def resolve(path: str, key: str) -> object:
    """The object at ``path`` (``package.module:Name``); ``key`` names the config key in errors."""
    if not is_path(path):
        raise ValueError(f"{key}: {path!r} is neither a built-in name nor a path "
                         f"package.module:Name")
    module_name, _, attr = path.partition(":")
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)  # as `python -m` has it; the `swarm` script does not
    try:
        obj = importlib.import_module(module_name)
    except Exception as exc:  # user code: whatever its import raises is the user's to read
        raise ValueError(f"{key}: {path!r} does not import ({one_line(exc)})") from None
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ValueError(f"{key}: {path!r}: module {module_name} has no attribute "
                             f"{attr!r}") from None
    return obj
