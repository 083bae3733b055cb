"""The documentation against the code: names, paths, links and commands that README.md and docs/ show.

* every dotted ``cariface.`` name (module, class, function, attribute) imports and resolves;
* every repository path (``src/...``, ``conf/...``, ``docs/...``, ``benchmarks/...``, ``tests/...``,
  ``notebooks/...``, ``cariface/...``) and every relative Markdown link exists;
* every ``python -m cariface.<app> ...`` command of a Hydra app composes with its overrides as
  shown (the config keys and options exist), and the smoke-sized ones run as shown (``-m slow``).

The lab book (``docs/lab/``) is exempt from the name check and the commands: it is the historical
record, and quotes the modules, functions and overrides of its day. Its paths and links are checked
like every page's (a file that moves is a link to follow, not a fact of the day).
"""

from __future__ import annotations

import dataclasses
import fnmatch
import importlib
import os
import re
import shlex
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "src" / "cariface" / "conf"
LAB = REPO / "docs" / "lab"
PAGES = sorted([REPO / "README.md", *(REPO / "docs").rglob("*.md")])
REFERENCE = [p for p in PAGES if LAB not in p.parents]

# Paths that are named on purpose but do not exist in a clean clone, with the reason.
OPTIONAL_PATHS = {
    "conf/local/default.yaml": "gitignored: machine-specific settings each user may create",
    "src/cariface/conf/local/default.yaml": "the same file through the package path",
}

NAME = re.compile(r"(?<![\w./-])cariface(?:\.[A-Za-z_]\w*)+")
PATH = re.compile(r"(?<![\w./$~-])(?:src|conf|docs|benchmarks|tests|notebooks|cariface)/[\w./*-]*[\w*]")
LINK = re.compile(r"\]\(([^)\s]+)\)")
COMMAND = re.compile(r"python -m (cariface(?:\.\w+)+)")


def rel(page: Path) -> str:
    return str(page.relative_to(REPO))


def mentions(pattern: re.Pattern, pages) -> list[tuple[str, str]]:
    """(page, match) pairs, each pair once."""
    out = set()
    for page in pages:
        for m in pattern.finditer(page.read_text()):
            out.add((rel(page), m.group(0)))
    return sorted(out)


@lru_cache(maxsize=None)
def resolve(dotted: str) -> str | None:
    """None when ``dotted`` names something that exists, else why not.

    The longest prefix that imports as a module is imported; the rest is looked up with getattr
    (a dataclass field without a default counts as an attribute of its class)."""
    parts = dotted.split(".")
    module, err = None, None
    for i in range(len(parts), 0, -1):
        name = ".".join(parts[:i])
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name and not (e.name == name or name.startswith(e.name + ".")):
                return None if _optional_dependency(e.name) else f"importing {name}: {e}"
            continue
        except ImportError as e:
            err = f"importing {name}: {e}"
            continue
        break
    if module is None:
        return err or f"no module {parts[0]}"
    obj = module
    for attr in parts[i:]:
        if hasattr(obj, attr):
            obj = getattr(obj, attr)
        elif dataclasses.is_dataclass(obj) and attr in {f.name for f in dataclasses.fields(obj)}:
            return None
        else:
            return f"{'.'.join(parts[:i])}: no attribute {attr!r} on {getattr(obj, '__name__', obj)!r}"
        i += 1
    return None


def _optional_dependency(name: str) -> bool:
    """A third-party module the project treats as optional (an extra), absent here."""
    return name.split(".")[0] in {"submitit", "hydra_plugins", "face_recognition_models", "onnx", "onnxruntime",
                                  "ai_edge_litert", "wandb", "tensorboard"}


def path_exists(path: str) -> bool:
    if path in OPTIONAL_PATHS:
        return True
    path = path.split("::")[0].rstrip(".")
    root = REPO / "src" if path.startswith("cariface/") else REPO
    if any(ch in path for ch in "*?["):
        return any(root.glob(path))
    return (root / path).exists() or (root / f"{path}.py").is_file()  # a module named by its path


def test_dotted_names_exist():
    """Every ``cariface.x.y`` name of README.md and docs/ (but the lab book) resolves."""
    stale = [f"{page}: {name}: {why}" for page, name in mentions(NAME, REFERENCE) if (why := resolve(name))]
    assert not stale, "stale names in the docs:\n" + "\n".join(stale)


def test_repository_paths_exist():
    """Every repository path of README.md and docs/ (the lab book's included) exists."""
    missing = [f"{page}: {path}" for page, path in mentions(PATH, PAGES) if not path_exists(path)]
    assert not missing, "paths the docs name that are not in the repository:\n" + "\n".join(missing)


def test_relative_links_resolve():
    """Markdown links and images between pages (the lab book's included) point at existing files."""
    bad = []
    for page in PAGES:
        for m in LINK.finditer(page.read_text()):
            target = m.group(1).split("#")[0]
            if not target or re.match(r"[a-z]+:", target):
                continue
            if not (page.parent / target).exists():
                bad.append(f"{rel(page)}: {m.group(1)}")
    assert not bad, "broken links:\n" + "\n".join(bad)


def test_the_checks_catch_a_stale_reference():
    """The resolvers themselves: a renamed module, attribute or file is reported."""
    assert resolve("cariface.data.crop.crop_change") is None
    assert resolve("cariface.data.crop.no_such_function")
    assert resolve("cariface.no_such_module")
    assert resolve("cariface.model.input_spec.InputSpec") is None
    assert path_exists("conf/experiment/smoke.yaml") and path_exists("tests/train/test_ddp.py::test_x")
    assert path_exists("cariface/conf/train.yaml") and path_exists("benchmarks/*.py")
    assert not path_exists("docs/no_such_page.md")


# ---- commands -------------------------------------------------------------------------------

# python -m module -> its Hydra config; a module not listed, or whose config is not there, is an argparse
# tool: its name is checked above
HYDRA_APPS = {"cariface.train": "train", "cariface.evaluate": "evaluate", "cariface.predict": "predict",
              "cariface.export": "export", "cariface.synth": "synth", "cariface.fit": "fit",
              "cariface.slurm_preview": "train", "cariface.fit.table3": "table3",
              "cariface.detect.calibrate_on_synthetic": "calibrate_on_synthetic"}


def shown_commands(pages) -> list[tuple[str, str]]:
    """(page, command line) for every ``python -m cariface.X ...`` the pages show: lines of code
    blocks (``\\`` continuations joined, trailing ``# comments`` dropped) and inline code spans."""
    out = []
    for page in pages:
        text = page.read_text()
        blocks = re.findall(r"```[a-z]*\n(.*?)```", text, flags=re.S)
        for block in blocks:
            block = block.replace("\\\n", " ")
            for line in block.splitlines():
                if line.strip().startswith("python -m cariface"):
                    out.append((rel(page), re.sub(r"\s+#.*$", "", line).strip()))
        prose = re.sub(r"```[a-z]*\n.*?```", "", text, flags=re.S)
        for span in re.findall(r"`([^`]+)`", prose.replace("\n", " ")):
            if span.startswith("python -m cariface"):
                out.append((rel(page), span.strip()))
    return sorted(set(out))


def hydra_overrides(args: list[str]) -> list[str] | None:
    """The overrides of a command line as one job (the first of a sweep), or None when the line
    is a synopsis with optional parts (``[key=...]``) or placeholders for whole arguments."""
    out = []
    for a in args:
        if a in ("-m", "--multirun"):
            continue
        if a.startswith(("[", "-")) or "=" not in a:  # [optional parts], --flags, placeholders
            return None
        key, _, value = a.partition("=")
        if key.lstrip("+~") == "experiment" and value.startswith("glob("):
            pattern = value[5:-1].split(",")[0]
            names = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml") if fnmatch.fnmatch(p.stem, pattern))
            assert names, f"{a}: no experiment matches"
            value = names[0]
        elif "," in value and not value.startswith(("[", "{", "'", '"')):
            value = value.split(",")[0]  # a sweep: its first value
        if value.startswith("~/"):
            value = os.path.expanduser(value)  # as the shell expands it after "key="
        out.append(f"{key}={value}")
    return out


@pytest.fixture
def compose():
    """compose(config, overrides): the packaged configs, Hydra initialised once for the test."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    with initialize_config_module("cariface.conf", version_base="1.3"):
        yield lambda config, overrides: hydra_compose(config, overrides=overrides, return_hydra_config=True)
    GlobalHydra.instance().clear()


def test_documented_hydra_commands_compose(compose):
    """Each Hydra command the docs show composes as shown: every group option, key and value
    type exists (placeholders such as CKPT or DIR stand for values, which compose as strings)."""
    checked, bad, seen = 0, [], set()
    for page, line in shown_commands(REFERENCE):
        module = COMMAND.search(line).group(1)
        config = HYDRA_APPS.get(module)
        if config is None or not (CONF / f"{config}.yaml").is_file():
            continue
        args = shlex.split(line.split(module, 1)[1], posix=True)
        overrides = hydra_overrides(args)
        if overrides is None:
            continue
        if module == "cariface.slurm_preview":
            overrides = [*overrides, "launcher=slurm"]
        checked += 1
        if (config, *overrides) in seen:  # the same job shown twice composes once
            continue
        seen.add((config, *overrides))
        try:
            compose(config, overrides)
        except Exception as e:  # noqa: BLE001 - any failure is a stale command
            bad.append(f"{page}: {line}\n    {type(e).__name__}: {str(e).splitlines()[0]}")
    assert checked >= 20, f"only {checked} commands found: did the extraction break?"
    assert not bad, "documented commands that do not compose:\n" + "\n".join(bad)


# The smoke-sized commands the docs show, run as shown under -m slow: the first here, the DDP-on-CPU
# line by tests/train/test_ddp.py::test_the_documented_ddp_command_runs_as_shown (which also checks
# its validation figure against one process).
SMOKE_COMMANDS = [
    "python -m cariface.train +experiment=smoke",
    "python -m cariface.train +experiment=smoke trainer=ddp trainer.accelerator=cpu",
]


def test_the_smoke_commands_are_documented():
    from tests.train.test_ddp import DOCUMENTED

    assert DOCUMENTED in SMOKE_COMMANDS
    shown = {line for _, line in shown_commands(REFERENCE)}
    for cmd in SMOKE_COMMANDS:
        assert cmd in shown, f"{cmd!r} is no longer shown in README.md or docs/: update SMOKE_COMMANDS"


@pytest.mark.slow
def test_the_smoke_command_runs_as_shown(tmp_path, face_model):
    """The documented smoke training, run as a new user runs it (only the output folder is
    redirected, through the environment)."""
    env = {**os.environ, "CARIFACE_OUTPUT": str(tmp_path / "out"), "WANDB_MODE": "disabled", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, *shlex.split(SMOKE_COMMANDS[0])[1:]], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    metrics = list((tmp_path / "out" / "smoke" / "runs").glob("*/metrics.json"))
    assert len(metrics) == 1, f"expected one run folder with metrics.json, got {metrics}"


_DATE = re.compile(r"\b20\d\d-[01]\d-[0-3]\d\b")


def test_no_dates_in_code_or_configs(tmp_path):
    """Measured figures and their dates live in docs/; a dated line in src/ or conf/ is a lab note."""
    found = [f"{p.relative_to(REPO)}:{i}" for p in sorted((REPO / "src" / "cariface").rglob("*"))
             if p.suffix in (".py", ".yaml") for i, line in enumerate(p.read_text().splitlines(), 1)
             if _DATE.search(line)]
    assert found == []
    # the check sees a date where one is
    planted = tmp_path / "x.py"
    planted.write_text("# measured 2026-12-25\n")
    assert _DATE.search(planted.read_text())
