"""Optional dependencies: import one, or fail with one line naming the command that installs it.

Every optional import goes through `require` (or `installed`, where a missing package only
skips a step), and every missing extra is a `MissingExtraError`.

walkit-data is installed from a clone (`pip install -e .`), from a path, from git or from a
wheel, not only from a package index, so the hint is the pip command for the way this copy was
installed (`install_command`): the distribution's `direct_url.json` (PEP 610) tells it, and a
copy that is not installed at all (run from `src/` on PYTHONPATH) names its own clone.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import shlex
from pathlib import Path
from types import ModuleType
from typing import Any, Final
from urllib.parse import unquote, urlparse

from walkit_data.errors import WalkitError

DISTRIBUTION = "walkit-data"
# The one line of a missing extra. Its fields: `purpose` (what needs the package), `shown` (the
# package's name for people), `module` (its import name), `install` (the pip command) and
# `error` (the ImportError's message).
NEEDS_LINE: Final = "{purpose} needs {shown}: install the extra with {install}"


class MissingExtraError(WalkitError):
    """An optional package is not installed; the message names the extra to install."""


def install_command_for(
    extra: str,
    *,
    installed: bool,
    direct_url: dict[str, Any] | None,
    package_dir: Path,
    cwd: Path,
) -> str:
    """The pip command installing `extra` for a walkit-data installed as the arguments say.

    Args:
        extra: the extra ("hf", "export", ...).
        installed: a walkit-data distribution is installed.
        direct_url: its PEP 610 `direct_url.json` (None: installed from an index).
        package_dir: the folder of the imported `walkit_data` package.
        cwd: the working folder (a clone's own folder is named `.`).
    """

    def path_form(folder: Path, editable: bool) -> str:
        shown = "." if folder.resolve() == cwd.resolve() else str(folder)
        return f"pip install {'-e ' if editable else ''}{shlex.quote(f'{shown}[{extra}]')}"

    if installed and direct_url is not None:
        url = str(direct_url.get("url", ""))
        if "vcs_info" in direct_url:
            vcs = direct_url["vcs_info"]
            commit = vcs.get("requested_revision") or vcs.get("commit_id")
            source = f"{vcs.get('vcs', 'git')}+{url}" + (f"@{commit}" if commit else "")
            return f"pip install {shlex.quote(f'{DISTRIBUTION}[{extra}] @ {source}')}"
        parsed = urlparse(url)
        if "dir_info" in direct_url and parsed.scheme == "file":
            folder = Path(unquote(parsed.path))
            return path_form(folder, bool(direct_url["dir_info"].get("editable", False)))
        if url:  # a wheel or an archive
            return f"pip install {shlex.quote(f'{DISTRIBUTION}[{extra}] @ {url}')}"
    if installed:
        return f"pip install {shlex.quote(f'{DISTRIBUTION}[{extra}]')}"
    clone = package_dir.parent.parent  # src/walkit_data -> the clone
    if (clone / "pyproject.toml").is_file():
        return path_form(clone, editable=True)
    return f"pip install -e '<your walkit-data clone>[{extra}]'"


def install_command(extra: str) -> str:
    """The pip command that installs `extra` for this copy of walkit-data, as it is installed.

    A copy imported from a clone's `src/` (an editable install, or PYTHONPATH) names that
    clone; a copy in site-packages is described by its distribution's direct_url.json.
    """
    from importlib.metadata import PackageNotFoundError, distribution

    import walkit_data

    package_dir = Path(walkit_data.__file__).resolve().parent
    if (
        package_dir.parent.name == "src"
        and (package_dir.parent.parent / "pyproject.toml").is_file()
    ):
        return install_command_for(
            extra, installed=False, direct_url=None, package_dir=package_dir, cwd=Path.cwd()
        )
    direct_url: dict[str, Any] | None = None
    installed = True
    try:
        text = distribution(DISTRIBUTION).read_text("direct_url.json")
        loaded = json.loads(text) if text else None
        direct_url = loaded if isinstance(loaded, dict) else None
    except PackageNotFoundError:
        installed = False
    except ValueError:  # an unreadable direct_url.json: as if from an index
        direct_url = None
    return install_command_for(
        extra, installed=installed, direct_url=direct_url, package_dir=package_dir, cwd=Path.cwd()
    )


def require(
    module: str,
    extra: str,
    purpose: str = "",
    *,
    shown: str | None = None,
    line: str = NEEDS_LINE,
) -> ModuleType:
    """Import `module`, or raise naming the pip command that installs `extra`.

    Args:
        module: the import name (e.g. "huggingface_hub", "pympi.Elan").
        extra: the walkit-data extra that installs it (e.g. "hf").
        purpose: what needs it, for the message (e.g. "pushing a dataset").
        shown: the package's name in the message when not its import name (e.g. "PyTorch").
        line: the message, with `NEEDS_LINE`'s fields; the exports and ELAN keep their own
            wording.

    Raises:
        MissingExtraError: the module cannot be imported.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        reason = line.format(
            purpose=purpose,
            shown=shown or module,
            module=module,
            install=install_command(extra),
            error=exc,
        )
        raise MissingExtraError(reason) from exc


def installed(module: str) -> bool:
    """Whether `module` can be found, without importing it: for a step a missing extra skips."""
    return importlib.util.find_spec(module) is not None
