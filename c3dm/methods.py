"""The method catalogue: one folder a method, each registering its torch-free configuration.

A method is a package ``c3dm/policies/<name>/`` (or one under a folder named in the
environment variable ``C3DM_METHOD_PATH``, ``os.pathsep``-separated) with

* ``configuration.py`` -- torch-free: a :class:`PolicySettings` subclass (every setting with
  its type, range and default; pydantic, strict, so errors quote the bad value and what is
  allowed) and ``METHOD = Method(...)``: name, display name, version, the settings class,
  which top-level run fields it reads and under which setting name (``run_fields``), which
  evaluation-only run fields apply (``eval_fields``), named ``presets`` and the preset each
  task brings (``task_presets``), and ``modeling`` (``module:Class`` of its policy);
* ``modeling.py`` -- the :class:`c3dm.policies.base.Policy` subclass;
* ``golden.json`` -- its stored outputs per version (:mod:`c3dm.golden`).

:func:`methods` imports every ``configuration`` module found (the configuration registers
itself on import); the service, the spec, the workers, the reports and the tests find methods
only through it.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

METHOD_PATH_ENV = "C3DM_METHOD_PATH"
KEYLESS = "keyless_default"  # a setting's marker: see PolicySettings.keyless_defaults
INFERENCE = "inference_only"  # a setting's marker: see PolicySettings.inference_settings
_REGISTRY: dict[str, Method] = {}
_LOADED: set[str] = set()
_SCANNED: set[str] = set()  # the C3DM_METHOD_PATH values already discovered


class ConfigError(ValueError):
    """A bad policy setting; the message quotes the value and the valid ones."""


class PolicySettings(BaseModel):
    """Settings every policy has. Subclasses add their own; all are immutable and strict."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    encoder_width: int = Field(16, ge=4, le=256, description="first ResNet stage's width; "
                               "the stages are w, 2w, 4w, 8w")
    hidden: int = Field(256, ge=8, le=4096, description="MLP width")
    embed: int = Field(256, ge=8, le=4096, description="image embedding size")
    rotate_aug: bool = Field(True, description="rotation augmentation of image and action")
    supersample: int = Field(2, ge=1, le=8, description="samples per output pixel, per axis")
    yaw_circle: bool = Field(True, description="every network sees a periodic yaw as "
                             "(cos, sin); false: as its normalised angle (before version 4 "
                             "of C3DM and version 2 of the baselines, the default)")
    precision: Literal["fp32", "bf16"] = Field(
        "fp32", description="the image networks' convolutions: fp32, or bfloat16 by autocast "
        "(about 1.5x faster training on CPUs with AMX / AVX-512 BF16); the rest stays fp32",
        json_schema_extra={KEYLESS: True})

    @classmethod
    def keyless_defaults(cls) -> dict[str, Any]:
        """Settings added after results were recorded, with the default that computes what
        was computed before they existed: at that default a key leaves them out, so earlier
        results keep their keys (:func:`c3dm.spec.run_key`)."""
        return {name: f.default for name, f in cls.model_fields.items()
                if (f.json_schema_extra or {}).get(KEYLESS)}

    @classmethod
    def inference_settings(cls) -> frozenset[str]:
        """Settings only ``predict`` reads (marked ``json_schema_extra={INFERENCE: True}``):
        the trained model's key leaves them out, so a sweep over them trains once, like an
        evaluation-only run field; a model reused from the cache is evaluated with the run's
        values (:meth:`c3dm.policies.base.Policy.set_inference`)."""
        return frozenset(name for name, f in cls.model_fields.items()
                         if (f.json_schema_extra or {}).get(INFERENCE))

    @property
    def widths(self) -> tuple[int, ...]:
        w = self.encoder_width
        return (w, 2 * w, 4 * w, 8 * w)


@dataclass(frozen=True)
class Method:
    """A method's torch-free description (module docstring).

    ``inapplicable(settings) -> set`` names run fields that do not apply for these settings
    (C3DM-Mask has no zoom ratio); ``defaults(settings) -> dict`` gives defaults that depend on
    other settings (K = 10 noisy samples for the mask); ``label(settings) -> str`` its name
    in tables (C3DM-Mask). ``golden_variants``: extra settings whose outputs the golden test
    stores beside the defaults and the presets.
    """

    name: str
    display: str
    version: int
    settings: type[PolicySettings]
    modeling: str
    run_fields: dict[str, str] = field(default_factory=lambda: {"encoder_width":
                                                                "encoder_width"})
    eval_fields: tuple[str, ...] = ()
    presets: dict[str, dict[str, Any]] = field(default_factory=dict)
    task_presets: dict[str, str] = field(default_factory=dict)
    inapplicable: Callable[[dict], set[str]] = lambda settings: set()
    defaults: Callable[[dict], dict] = lambda settings: {}
    label: Callable[[dict], str] | None = None
    golden_variants: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = set(self.settings.model_fields)
        for run_field, setting in self.run_fields.items():
            if setting not in names:
                raise ValueError(f"method {self.name}: run field {run_field!r} maps to unknown "
                                 f"setting {setting!r}")
        for preset, values in self.presets.items():
            self.settings.model_validate(values)  # a bad preset fails at registration
            if set(values) - names:
                raise ValueError(f"method {self.name}: preset {preset!r} has unknown settings")
        for task, preset in self.task_presets.items():
            if preset not in self.presets:
                raise ValueError(f"method {self.name}: task {task!r} names unknown preset "
                                 f"{preset!r}")

    @property
    def reads(self) -> set[str]:
        """Every top-level run field this method reads (training and evaluation)."""
        return set(self.run_fields) | set(self.eval_fields)

    def display_for(self, settings: dict | None) -> str:
        return self.label(settings or {}) if self.label and settings else self.display

    def policy_class(self):
        module, cls = self.modeling.split(":")
        return getattr(importlib.import_module(module), cls)


def register(method: Method) -> Method:
    """Add ``method`` to the catalogue (a configuration module calls this on import)."""
    old = _REGISTRY.get(method.name)
    if old is not None and old.modeling != method.modeling:
        raise ValueError(f"two methods are named {method.name!r}: {old.modeling} and "
                         f"{method.modeling}")
    _REGISTRY[method.name] = method
    return method


def _folders() -> list[tuple[str, Path]]:
    """(package prefix, folder holding method packages), the built-in one first."""
    out = [("c3dm.policies", Path(__file__).parent / "policies")]
    for entry in os.environ.get(METHOD_PATH_ENV, "").split(os.pathsep):
        if entry.strip():
            out.append(("", Path(entry).expanduser().resolve()))
    return out


def _discover() -> None:
    path = os.environ.get(METHOD_PATH_ENV, "")
    if path in _SCANNED:
        return
    _SCANNED.add(path)
    for prefix, folder in _folders():
        if not folder.is_dir():
            continue
        for pkg in sorted(folder.iterdir()):
            if not (pkg / "configuration.py").is_file() or pkg.name.startswith((".", "_")):
                continue
            if prefix:
                name = f"{prefix}.{pkg.name}.configuration"
            else:  # a method folder outside the library: importable from its parent folder
                if str(folder) not in sys.path:
                    sys.path.append(str(folder))
                name = f"{pkg.name}.configuration"
            if name in _LOADED:
                continue
            _LOADED.add(name)
            importlib.import_module(name)


def methods() -> dict[str, Method]:
    """Every registered method by name (discovered on first use)."""
    _discover()
    return dict(_REGISTRY)


def method(name: str) -> Method:
    found = methods()
    if name not in found:
        raise ValueError(f"unknown method {name!r}; valid: {', '.join(found)}")
    return found[name]


def method_fields() -> set[str]:
    """Run fields that only some methods read (they resolve to null for the others)."""
    out: set[str] = set()
    for m in methods().values():
        out |= m.reads
    return out
