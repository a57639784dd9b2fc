"""The README's commands and CI agree; documented commands name files that exist."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_commands():
    text = (ROOT / "README.md").read_text()
    quickstart = text.split("## Quickstart", 1)[1].split("## ", 1)[0]
    return re.findall(r"```bash\n(.*?)\n```", quickstart, re.S)


def test_readme_quickstart_has_two_commands_and_ci_runs_the_test_one():
    cmds = readme_commands()
    assert len(cmds) == 2 and all("\n" not in c for c in cmds)
    main_job, tests = cmds
    assert "pytest" in tests and "pytest" not in main_job
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert tests in ci  # exactly as README gives it


def user_docs() -> list[Path]:
    """README.md and the docs tree's pages (docs/lab holds raw files, not pages)."""
    return [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").rglob("*.md")
                                        if "lab" not in p.relative_to(ROOT / "docs").parts)]


def test_recipes_named_in_docs_exist():
    for doc in user_docs():
        for script in re.findall(r"recipes/([a-z0-9_]+\.py)", doc.read_text()):
            assert (ROOT / "recipes" / script).is_file(), (doc.name, script)


# ------------------------------------------------------------- documented recipe commands compose
def documented_commands():
    """(doc, command) for every recipe / ``airl-torchrl imitate|transfer|experts`` command in
    the ```bash blocks of README.md and the docs tree."""
    for doc in user_docs():
        for block in re.findall(r"```bash\n(.*?)```", doc.read_text(), re.S):
            for line in block.replace("\\\n", " ").splitlines():
                line = line.strip()
                m = re.match(r"python (\.\./)?recipes/(\w+\.py)|airl-torchrl (imitate|transfer|experts)\b", line)
                # the hydra recipes (not argparse scripts such as ch4_report.py or bench_loops.py)
                if m and (m.group(3) or 'config_name="' in (ROOT / "recipes" / m.group(2)).read_text()):
                    yield doc.name, line


def command_config(command: str) -> tuple[str, list[str]]:
    """The config name and the hydra overrides (hydra's own settings dropped) of a command."""
    import shlex

    words = shlex.split(command, comments=True)
    if words[0] == "python":
        script = (ROOT / "recipes" / Path(words[1]).name).read_text()
        name = re.search(r'config_name="(\w+)"', script).group(1)
    else:
        name = {"imitate": "off_policy_airl", "transfer": "transfer", "experts": "experts"}[words[1]]
    args, overrides = words[2:], []
    while args:
        word = args.pop(0)
        if word in ("--config-name", "-cn"):
            name = args.pop(0)
        elif word not in ("-m", "--multirun", "--print-config"):
            overrides.append(word)
    return name, overrides


def test_documented_recipe_commands_compose_into_valid_configs():
    import itertools

    from hydra.core.override_parser.overrides_parser import OverridesParser

    from airl_torchrl.cli import compose
    from airl_torchrl.configs import parse_composed

    parser = OverridesParser.create()
    commands = list(documented_commands())
    assert len(commands) > 20
    for doc, command in commands:
        name, words = command_config(command)
        parsed = [o for o in parser.parse_overrides(words) if not o.is_hydra_override()]
        choices = [[f"{o.input_line.split('=', 1)[0]}={v}" for v in o.sweep_string_iterator()]
                   if o.is_sweep_override() else [o.input_line] for o in parsed]
        for overrides in itertools.product(*choices):
            try:
                parse_composed(compose(name, list(overrides)))  # checked as the recipe checks it
            except Exception as err:  # noqa: BLE001 - name the command that is wrong
                raise AssertionError(f"{doc}: {command!r} ({list(overrides)}): {err}") from err


def test_composition_walkthrough_quotes_the_example_as_it_is():
    doc = (ROOT / "docs" / "concepts" / "composition.md").read_text()
    example = (ROOT / "examples" / "compose_airl_sac.py").read_text()
    excerpts = re.findall(r"```python\n(.*?)```", doc, re.S)
    assert len(excerpts) >= 5
    for excerpt in excerpts:
        assert excerpt in example, excerpt
    for command in re.findall(r"^python (examples/\S+\.py)", doc, re.M):
        assert (ROOT / command).is_file(), command


# ------------------------------------------------------------------------------- docs/api.md
API = ROOT / "docs" / "api.md"


def resolve(dotted: str):
    """A module or an attribute of one, by its dotted name."""
    import importlib

    try:
        return importlib.import_module(dotted)
    except ModuleNotFoundError:
        module, _, name = dotted.rpartition(".")
        return getattr(importlib.import_module(module), name)


def documented_parameters(signature: str) -> tuple[list[str], bool]:
    """The parameter names of a documented signature line, and whether it ends with ``...``."""
    inner, parts, depth, quote, word = signature[signature.index("(") + 1:signature.rindex(")")], [], 0, None, ""
    for ch in inner + ",":
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(word.strip())
            word = ""
            continue
        word += ch
    names = [p.split("=")[0].strip().lstrip("*") for p in parts if p not in ("*", "/", "...", "")]
    return names, "..." in parts


def test_api_page_names_exist_and_signatures_match_the_code():
    import inspect

    text = API.read_text()
    headings = re.findall(r"^### `([\w.]+)`", text, re.M)
    entries = re.findall(r"^### `([\w.]+)`\n\n`([^`]+)`", text, re.M)
    assert len(headings) >= 40 and [h for h, _ in entries] == headings  # each has a signature
    for dotted, signature in entries:
        obj, short = resolve(dotted), dotted.rsplit(".", 1)[1]
        assert signature.startswith(short + "("), (dotted, signature)
        names, more = documented_parameters(signature)
        real = [p for p in inspect.signature(obj).parameters if p != "self"]
        if more:
            it = iter(real)
            assert all(n in it for n in names), (dotted, names, real)  # in order, a subset
        else:
            assert names == real, (dotted, names, real)
    for dotted in set(re.findall(r"`(airl_torchrl(?:\.\w+)+)", text)):
        resolve(dotted)  # every name the page mentions exists


def test_api_page_examples_run():
    import torch

    torch.set_num_threads(1)
    blocks = re.findall(r"```python\n(.*?)```", API.read_text(), re.S)
    assert len(blocks) >= 12
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/api.md example {i + 1}", "exec"), {})


@pytest.mark.parametrize("page", ["index.md", "getting-started.md"])
def test_the_landing_pages_python_examples_run(page):
    import torch

    torch.set_num_threads(1)
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / page).read_text(), re.S)
    assert blocks
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/{page} example {i + 1}", "exec"), {})


def test_the_docs_site_builds_strictly(tmp_path):
    """mkdocs with mkdocstrings (the API pages from the docstrings): a broken link, a missing
    page, a page left out of the nav or a reference to a name that does not exist fails."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                          str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-4000:]
    assert (tmp_path / "site" / "reference" / "objectives" / "index.html").is_file()
