"""Documented calls cannot silently break: the README's snippets and the notebooks' library calls.

- every ````python```` block of ``README.md`` runs (they are small and fast);
- every command of its ``bash`` blocks names a script, module or make target that exists;
- every library call written inline in the README (```Name(kw=...)```, ```Name.attr```) and
  every library name, attribute and keyword the tutorial notebooks use exists, with keywords
  checked against the signatures (a keyword taken only by a deprecation shim counts as broken);
- the deprecations of 0.2 (``CHANGELOG.md``): 0.1's calls work with a ``DeprecationWarning``
  naming the replacement, give the same objects as the new calls, and are removed on time.
"""

from __future__ import annotations

import ast
import contextlib
import importlib
import importlib.util
import inspect
import io
import re
import tomllib
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

import torchrl_demorl
from torchrl_demorl._deprecation import REMOVAL
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.planners import (
    DMDIterations,
    DMDMPCPlanner,
    GaussianProposal,
    PreviousMeanShift,
    make_shift,
)

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py"))
# the subpackages whose __all__ is the public API (CHANGELOG.md)
PUBLIC_MODULES = [
    "torchrl_demorl.collectors",
    "torchrl_demorl.data",
    "torchrl_demorl.envs",
    "torchrl_demorl.envs.analytic",
    "torchrl_demorl.evaluation",
    "torchrl_demorl.model_based",
    "torchrl_demorl.models",
    "torchrl_demorl.objectives",
    "torchrl_demorl.planners",
    "torchrl_demorl.schedules",
    "torchrl_demorl.validation",
]


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def _public_names() -> dict[str, object]:
    names = {}
    for module_name in PUBLIC_MODULES:
        module = importlib.import_module(module_name)
        for name in getattr(module, "__all__", []):
            names[name] = getattr(module, name)
    return names


def _bad_keywords(target, keywords) -> list[str]:
    """The keywords ``target`` does not take as named parameters (``**deprecated`` excluded)."""
    try:
        params = inspect.signature(target).parameters
    except (TypeError, ValueError):  # a builtin without a signature: nothing to check
        return []
    var_kw = [p for p in params.values() if p.kind is inspect.Parameter.VAR_KEYWORD]
    if var_kw and var_kw[0].name != "deprecated":
        return []  # a real **kwargs (e.g. passed on to another callable)
    named = {n for n, p in params.items() if p.kind is not inspect.Parameter.VAR_KEYWORD}
    return sorted(k for k in keywords if k not in named)


def _resolve(root, attrs: list[str]):
    obj = root
    for attr in attrs:
        obj = getattr(obj, attr)  # raises AttributeError: the documented name is gone
    return obj


# ---------------------------------------------------------------- README
def test_readme_has_python_snippets():
    assert _blocks(README, "python"), "README.md lost its python snippet(s)"


@pytest.mark.parametrize("index", range(len(_blocks(README, "python"))))
def test_readme_python_block_runs(index):
    code = _blocks(README, "python")[index]
    stdout = io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(stdout):
        warnings.simplefilter("error", FutureWarning)  # e.g. the collector's missing primer
        warnings.filterwarnings("error", category=DeprecationWarning, module="torchrl_demorl")
        exec(compile(code, f"README.md python block {index}", "exec"), {"__name__": "__readme__"})


def test_readme_commands_name_existing_scripts_and_targets():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([A-Za-z][\w-]*):", makefile, flags=re.M))
    checked = 0
    for block in _blocks(README, "bash"):
        for line in block.splitlines():
            line = line.split("#")[0].strip()
            if match := re.match(r"make ([\w-]+)", line):
                assert match.group(1) in targets, f"README: make {match.group(1)}: no such target"
                checked += 1
            if match := re.search(r"python -m ([\w.]+)", line):
                assert importlib.util.find_spec(match.group(1)), f"README: no module {line}"
                checked += 1
            elif match := re.search(r"python (\S+\.py)", line):
                assert (ROOT / match.group(1)).is_file(), f"README: no script {match.group(1)}"
                checked += 1
    assert checked >= 10


def _inline_calls(text: str):
    """``(dotted name, keywords)`` of every ``Name(...)`` and ``Name.attr`` in inline code."""
    for span in re.findall(r"(?<!`)`([^`\n]+)`(?!`)", text):
        for match in re.finditer(r"\b([A-Za-z_]\w*(?:\.\w+)*)(\()?", span):
            dotted, call = match.group(1), match.group(2)
            keywords = []
            if call:  # the keywords at depth 0 of the balanced parentheses
                depth, args = 1, ""
                for char in span[match.end() :]:
                    depth += (char == "(") - (char == ")")
                    if depth == 0:
                        break
                    args += char if depth == 1 else ""
                keywords = re.findall(r"(?:^|,)\s*(\w+)=", args)
            yield dotted, keywords


def test_readme_library_calls_exist():
    public = _public_names()
    checked = 0
    for dotted, keywords in _inline_calls(README):
        head, *attrs = dotted.split(".")
        if head not in public or (not attrs and not keywords and not callable(public[head])):
            continue
        target = _resolve(public[head], attrs)
        assert not _bad_keywords(target, keywords), (
            f"README documents {dotted}({', '.join(k + '=' for k in keywords)}) but "
            f"{_bad_keywords(target, keywords)} are not parameters of {dotted}"
        )
        checked += 1
    assert checked >= 20, checked


# ---------------------------------------------------------------- notebooks
def _instance_attributes(cls: type) -> set[str]:
    """The ``self.<name>`` (and registered buffers) a class or one of its bases assigns."""
    names = set()
    for base in cls.__mro__:
        with contextlib.suppress(OSError, TypeError):
            source = inspect.getsource(base)
            names |= set(re.findall(r"self\.(\w+)\s*(?::[^=\n]+)?=", source))
            names |= set(re.findall(r"register_(?:buffer|parameter|module)\(\s*[\"'](\w+)", source))
    return names


def _check_notebook(path: Path) -> int:
    tree = ast.parse(path.read_text())
    library: dict[str, object] = {}  # local name -> library object
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("torchrl_demorl"):
            module = importlib.import_module(node.module)
            for alias in node.names:
                assert hasattr(module, alias.name), f"{path.name}: {node.module}.{alias.name} gone"
                library[alias.asname or alias.name] = getattr(module, alias.name)
    assert library, f"{path.name} imports nothing from torchrl_demorl"
    # variables built by a library class, e.g. ``planner = DMDMPCPlanner(...)``
    instances: dict[str, type] = {}
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Name)
            and isinstance(node.value, ast.Call)
            and isinstance(node.value.func, ast.Name)
            and isinstance(library.get(node.value.func.id), type)
        ):
            instances[node.targets[0].id] = library[node.value.func.id]
    checked = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            value = node.func
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load):
            value = node
        else:
            continue
        chain = []
        while isinstance(value, ast.Attribute):
            chain.insert(0, value.attr)
            value = value.value
        if not isinstance(value, ast.Name):
            continue
        where = f"{path.name}:{node.lineno}: {'.'.join([value.id, *chain])}"
        if value.id in library:
            try:
                target = _resolve(library[value.id], chain)
            except AttributeError as error:
                raise AssertionError(f"{where}: {error}") from None
        elif value.id in instances and chain:
            cls = instances[value.id]
            assert hasattr(cls, chain[0]) or chain[0] in _instance_attributes(cls), where
            if len(chain) > 1 or not hasattr(cls, chain[0]):
                continue
            target = getattr(cls, chain[0])
        else:
            continue
        if isinstance(node, ast.Call):
            keywords = [k.arg for k in node.keywords if k.arg is not None]
            assert not _bad_keywords(target, keywords), (
                f"{where}(...): {_bad_keywords(target, keywords)} are not its parameters"
            )
        checked += 1
    return checked


def test_every_notebook_is_checked():
    # each tutorial notebook's script is among those whose library calls are checked below
    paired = sorted(p.stem for p in (ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    assert paired and [p.stem for p in NOTEBOOKS] == paired


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_library_calls_exist(path):
    assert _check_notebook(path) >= 5


def test_notebook_check_catches_a_moved_keyword(tmp_path):
    script = tmp_path / "old.py"
    script.write_text(
        "from torchrl_demorl.planners import DMDMPCPlanner\n"
        "planner = DMDMPCPlanner(env=None, horizon=3, alpha=1.0, action_std=0.3)\n"
    )
    with pytest.raises(AssertionError, match="action_std"):
        _check_notebook(script)
    script.write_text(
        "from torchrl_demorl.planners import DMDMPCPlanner\n"
        "planner = DMDMPCPlanner(env=None, horizon=3, alpha=1.0)\n"
        "planner.plan_rollot(None)\n"
    )
    with pytest.raises(AssertionError, match="plan_rollot"):
        _check_notebook(script)


# ---------------------------------------------------------------- deprecations
def test_version_bumped_in_both_places():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["version"] == torchrl_demorl.__version__ == "0.2.0"


def test_deprecation_deadline():
    """Fails once the version reaches the release that removes 0.2's deprecations."""
    version = tuple(int(p) for p in torchrl_demorl.__version__.split(".")[:2])
    removal = tuple(int(p) for p in REMOVAL.split("."))
    assert version < removal, (
        f"torchrl_demorl {torchrl_demorl.__version__} reached {REMOVAL}: remove the deprecated "
        "arguments (grep pop_deprecated / warn_deprecated) and their CHANGELOG entries"
    )


def _plan(planner):
    td = TensorDict({"observation": torch.tensor([[-1.0, 0.0, 0.0], [0.5, 0.8, 1.0]])}, [2])
    planner.proposal.generator = torch.Generator().manual_seed(0)
    return planner(td)


def test_old_action_std_warns_and_builds_the_same_planner():
    common = dict(horizon=6, alpha=1.0, shift="previous", num_candidates=32)
    with pytest.warns(DeprecationWarning, match=r"Use proposal=GaussianProposal\(action_std"):
        old = DMDMPCPlanner(env=PendulumDynamicsEnv(), action_std=0.3, **common)
    new = DMDMPCPlanner(
        env=PendulumDynamicsEnv(), proposal=GaussianProposal(action_std=0.3), **common
    )
    assert repr(old.proposal) == repr(new.proposal)
    assert torch.equal(old._base_std, new._base_std)
    assert torch.equal(old._base_std, torch.tensor(0.3))  # not the default quarter range
    out_old, out_new = _plan(old), _plan(new)
    assert torch.equal(out_old["action"], out_new["action"])
    key = ("next", "_dmd_previous_mean")
    assert torch.equal(out_old[key], out_new[key])


@pytest.mark.parametrize(
    ("old", "new", "attr", "match"),
    [
        ({"optim_steps": 3}, {"iterations": DMDIterations(steps=3)}, "iterations", "steps="),
        (
            {"previous_fill": "zero"},
            {"shift": PreviousMeanShift(fill="zero")},
            "shift",
            r"PreviousMeanShift\(fill",
        ),
        (
            {"std_source": "fixed", "covariance_step": 0.5},
            {"proposal": GaussianProposal(covariance_step=0.5)},
            "proposal",
            "covariance_step",
        ),
        ({"max_batch_elements": 7}, {}, "stepper", "max_batch_elements"),
    ],
)
def test_old_planner_keywords_map_to_their_objects(old, new, attr, match):
    common = dict(horizon=4, alpha=1.0, shift="previous", num_candidates=16)
    with pytest.warns(DeprecationWarning, match=match):
        planner_old = DMDMPCPlanner(env=PendulumDynamicsEnv(), **{**common, **old})
    planner_new = DMDMPCPlanner(env=PendulumDynamicsEnv(), **{**common, **new})
    if attr == "stepper":
        assert planner_old.stepper.max_batch_elements == 7
    else:
        assert repr(getattr(planner_old, attr)) == repr(getattr(planner_new, attr))
    assert torch.equal(_plan(planner_old)["action"], _plan(planner_new)["action"])


def test_old_keyword_beside_its_object_and_unknown_keywords_are_refused():
    env = PendulumDynamicsEnv()
    with pytest.raises(TypeError, match="proposal= and its deprecated keywords"):
        with pytest.warns(DeprecationWarning):
            DMDMPCPlanner(
                env=env, horizon=3, alpha=1.0, shift="zero", action_std=0.3,
                proposal=GaussianProposal(),
            )  # fmt: skip
    with pytest.raises(TypeError, match="unexpected keyword argument 'action_sd'"):
        DMDMPCPlanner(env=env, horizon=3, alpha=1.0, shift="zero", action_sd=0.3)


def test_removed_planner_switches_and_methods_warn():
    env = PendulumDynamicsEnv()
    with pytest.warns(DeprecationWarning, match=r"check_finite=\.\.\.\) is deprecated.*no effect"):
        planner = DMDMPCPlanner(env=env, horizon=3, alpha=1.0, shift="previous", check_finite=True)
    with pytest.warns(DeprecationWarning, match=r"reset\(\) is deprecated.*make_tensordict_primer"):
        planner.reset()
    with pytest.warns(DeprecationWarning, match=r"Use make_shift\(PreviousMeanShift\(fill"):
        assert (
            repr(make_shift("previous", previous_fill="zero")) == "PreviousMeanShift(fill='zero')"
        )


def test_robot_names_moved_from_envs_warn_and_resolve():
    import torchrl_demorl.envs

    with pytest.warns(DeprecationWarning, match=r"Use torchrl_demorl.robots.Leg2REnv instead"):
        cls = torchrl_demorl.envs.Leg2REnv
    from torchrl_demorl.robots import Leg2REnv

    assert cls is Leg2REnv
    with pytest.raises(AttributeError, match="no attribute 'Leg3REnv'"):
        torchrl_demorl.envs.Leg3REnv  # noqa: B018
