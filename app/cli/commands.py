"""Imports every command module so that each registers its commands on the typer app."""

import importlib
import pkgutil

import app.cli as _cli

for _mod in pkgutil.iter_modules(_cli.__path__):
    if _mod.name.startswith("cmd_"):
        importlib.import_module(f"app.cli.{_mod.name}")
