"""The layers import only downwards (ARCHITECTURE.md): the library never imports the others."""

import pkgutil
import subprocess
import sys

import c3dm


def test_the_library_imports_no_upper_layer():
    modules = [m.name for m in pkgutil.walk_packages(c3dm.__path__, "c3dm.")
               if m.name != "c3dm.cli"]  # the console entry point is the shell around all
    code = ("import importlib, sys\n"
            f"for name in {modules!r}:\n"
            "    importlib.import_module(name)\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('workers', 'service', 'reports'))\n"
            "assert not bad, bad\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
