"""The package's PEP 517 build backend: maturin's, with one default changed.

maturin's backend builds with ``--compatibility off`` when pip calls it (a wheel tagged
``linux_x86_64``, installable only where it was built). This one asks for ``--compatibility
pypi`` instead, unless ``MATURIN_PEP517_ARGS`` or pip's ``--config-settings build-args`` name a
compatibility themselves: maturin then tags the wheel with the lowest manylinux version its glibc
symbols allow and checks it as auditwheel does (decision B25). Everything else is maturin's.
"""

from __future__ import annotations

import shlex
from typing import Any, Mapping, Optional

import maturin
from maturin import (  # noqa: F401 - the rest of the interface, as maturin has it
    build_sdist,
    get_requires_for_build_editable,
    get_requires_for_build_sdist,
    get_requires_for_build_wheel,
    prepare_metadata_for_build_editable,
    prepare_metadata_for_build_wheel,
)

DEFAULT = ["--compatibility", "pypi"]


def _with_compatibility(config_settings: Optional[Mapping[str, Any]]) -> dict:
    args = maturin.get_maturin_pep517_args(config_settings)
    if not any(a in ("--compatibility", "--manylinux") or a.startswith(("--compatibility=", "--manylinux="))
               for a in args):
        args = [*args, *DEFAULT]
    settings = {k: v for k, v in (config_settings or {}).items() if k not in ("build-args", "maturin.build-args")}
    settings["build-args"] = shlex.join(args)
    return settings


def build_wheel(wheel_directory: str, config_settings: Optional[Mapping[str, Any]] = None,
                metadata_directory: Optional[str] = None) -> str:
    return maturin.build_wheel(wheel_directory, _with_compatibility(config_settings), metadata_directory)


def build_editable(wheel_directory: str, config_settings: Optional[Mapping[str, Any]] = None,
                   metadata_directory: Optional[str] = None) -> str:
    return maturin.build_editable(wheel_directory, _with_compatibility(config_settings), metadata_directory)
