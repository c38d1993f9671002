"""The README's and the documentation's code runs as written: every ```python block, and the
sb3-tempo / examples command lines of their bash blocks, each in a subprocess in one scratch
folder, the README first and then the site's pages in their table-of-contents order (a reader
who followed the README), with the step counts and sizes made small; and the configuration
reference lists every field with the code's defaults."""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from helpers import REPO_ROOT, PreloadedPython

DOCS = REPO_ROOT / "docs"
README = (REPO_ROOT / "README.md").read_text()


def toctree_pages() -> list[Path]:
    """The site's pages in the order of ``docs/index.md``'s toctrees (generated API pages left out)."""
    index = (DOCS / "index.md").read_text()
    pages = []
    for tree in re.findall(r"^```\{toctree\}\n(.*?)^```", index, flags=re.S | re.M):
        for line in tree.splitlines():
            entry = line.strip()
            if entry and not entry.startswith(":") and not entry.startswith("api/"):
                pages.append(DOCS / f"{entry}.md")
    return pages


def code_blocks(text: str) -> list[tuple[str, str]]:
    """The ```python / ```bash (any plain language) blocks of a Markdown text, in order."""
    return re.findall(r"^```(\w+)\n(.*?)^```", text, flags=re.S | re.M)


#: (where, language, code) of every block the tests run: the README's, then each page's.
SOURCES = [("README.md", README)] + [(str(page.relative_to(REPO_ROOT)), page.read_text()) for page in toctree_pages()]
BLOCKS = [(where, language, code) for where, text in SOURCES for language, code in code_blocks(text)]
#: Command lines of the bash blocks that the test runs (the rest install, test, retarget a
#: user's own file, run the study or need rl-zoo3).
RUNNABLE = re.compile(r"^(?:MUJOCO_GL=\w+ )?(?:sb3-tempo (?:train|evaluate|export|render --model)|python examples/)")


def shrink_python(code: str) -> str:
    """The block with small step counts: short learn() calls, short rollouts, fewer envs and episodes."""
    code = re.sub(r"\.learn\(\d[\d_]*", ".learn(64", code)
    code = re.sub(r"n_steps=\d+", "n_steps=32", code)
    code = re.sub(r"save_freq=\d+", "save_freq=32", code)
    code = re.sub(r"eval_every=[\d_]+", "eval_every=32", code)
    # (not where the call passes a recipe's **kwargs, which hold n_steps)
    code = re.sub(r'TempoPPO\("MlpPolicy", (\w+)(?![^)]*(?:n_steps|\*\*))', r'TempoPPO("MlpPolicy", \1, n_steps=64', code)
    code = code.replace("n_envs=4", "n_envs=2").replace("seeds=range(5)", "seeds=range(2)")
    return code


def shrink_command(line: str) -> list[str]:
    """A README command line as argv, with small steps and sizes."""
    # steps shrunk in proportion (a resumed run still goes on past the first), 64 to 128
    line = re.sub(r"--steps (\d+)", lambda m: f"--steps {min(128, max(64, int(m.group(1)) // 31))}", line.split("#")[0].strip())
    line = re.sub(r"--checkpoint-every \d+", "--checkpoint-every 32", line)
    argv = shlex.split(line)
    env_vars = list(itertools.takewhile(lambda a: re.match(r"^\w+=", a), argv))
    argv = argv[len(env_vars) :]
    if argv[0] == "sb3-tempo":
        argv = [sys.executable, "-m", "sb3_tempo.cli", *argv[1:]]
        command = argv[3]
    else:  # python examples/...
        argv = [sys.executable, str(REPO_ROOT / argv[1]), *argv[2:]]
        command = "train"
    if command == "train":
        argv += ["--n-steps", "64", "--disc-hidden", "16"] + (["--progress-every", "64"] if "sb3_tempo.cli" in argv else ["--no-progress-bar"])
    elif command == "export":
        argv = [("2" if prev == "--episodes" else a) for prev, a in zip([None, *argv], argv)] + ["--gif-seconds", "0.5"]
    elif command == "evaluate":
        argv = [("2" if prev == "--episodes" else a) for prev, a in zip([None, *argv], argv)]
    elif command == "render":
        argv += ["--seconds", "0.5", "--width", "64", "--height", "48", "--fast"]
    return argv


@pytest.fixture(scope="module")
def python():
    """Each block's program in its own process, forked from an interpreter with the heavy imports done."""
    runner = PreloadedPython(dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore"))
    yield runner
    runner.close()


#: The blocks in groups that run apart (each in its own scratch folder, so the slow test spreads
#: over the test processes): a page follows the pages of its group before it, in table-of-
#: contents order; the drop-in guide goes on from the README's quick start. Every page is in one.
GROUPS = {
    "readme": ("README.md", "docs/guides/drop-in.md"),
    "off-policy-checkpoints": ("docs/guides/off-policy.md", "docs/guides/checkpoints.md"),
}
GROUPS["guides"] = tuple(where for where, _ in SOURCES if not any(where in pages for pages in GROUPS.values()))
#: What each group leaves in its folder, read back after its blocks ran.
GROUP_OUTPUTS = {
    "readme": ("runs/quickstart/tempo.pt", "runs/walk4/vecnormalize.pkl", "run4.gif", "runs/run4-run-seed0/run.json"),
    "off-policy-checkpoints": ("runs/walk-resumed/run.json", "policies/sac-walk/model.zip", "sac-walk.gif"),
    "guides": ("runs/walk-batched/model.zip", "runs/h3d-walk/run.json"),
}


@pytest.mark.slow
@pytest.mark.parametrize("group", list(GROUPS))
def test_every_readme_and_guide_block_runs_as_written(group, tmp_path, python):
    def run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
        assert argv[0] == sys.executable
        return python.run(argv[1:], cwd)

    ran = []
    for index, (where, language, code) in enumerate(BLOCKS):
        if where not in GROUPS[group]:
            continue
        if language == "python":
            script = tmp_path / f"block{index}.py"
            script.write_text(shrink_python(code))
            result = run([sys.executable, str(script)], tmp_path)
            assert result.returncode == 0, f"{where} python block {index}:\n{code}\n--- stderr:\n{result.stderr[-3000:]}"
            ran.append(f"python block {index} of {where}")
        elif language == "bash":
            for line in code.replace("\\\n", " ").splitlines():  # a line continued with a backslash is one command
                if not RUNNABLE.match(line.strip()) or "logs/" in line or "tensorboard" in line:
                    continue
                argv = shrink_command(line)
                result = run(argv, tmp_path)
                assert result.returncode == 0, f"{where} line {line!r} as {argv}:\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
                ran.append(line)
    assert sum(r.startswith("python") for r in ran) >= 3 and any("sb3-tempo evaluate" in r for r in ran), ran
    for output in GROUP_OUTPUTS[group]:
        assert (tmp_path / output).is_file(), (output, ran)


def test_the_block_groups_hold_every_page_once():
    pages = [where for group in GROUPS.values() for where in group]
    assert sorted(pages) == sorted(where for where, _ in SOURCES)
    assert {"README.md", "docs/guides/drop-in.md", "docs/guides/checkpoints.md"} <= {where for where, _, _ in BLOCKS}


def test_the_forked_programs_run_as_in_a_fresh_interpreter(tmp_path, python):
    (tmp_path / "ok.py").write_text("import sys\nprint('out', sys.argv[1:], __name__)\nprint('err', file=sys.stderr)\nsys.exit(3)\n")
    (tmp_path / "unimported.py").write_text("torch.zeros(1)\n")  # preloaded in the parent, not imported here
    result = python.run([tmp_path / "ok.py", "a"], tmp_path)
    assert (result.returncode, result.stdout, result.stderr) == (3, "out ['a'] __main__\n", "err\n")
    missing = python.run([tmp_path / "unimported.py"], tmp_path)
    assert missing.returncode == 1 and "NameError: name 'torch' is not defined" in missing.stderr
    module = python.run(["-m", "sb3_tempo.cli", "--help"], tmp_path)
    assert module.returncode == 0 and "usage: sb3-tempo" in module.stdout


def test_readme_and_guide_blocks_are_complete_programs():
    python_blocks = [code for _, language, code in BLOCKS if language == "python"]
    for code in python_blocks:
        assert "import" in code, code  # each block brings its own imports
        if "SubprocVecEnv(" in code or "vec_env_cls=SubprocVecEnv" in code:
            assert 'if __name__ == "__main__":' in code, code
        if ".learn(" in code:
            assert "save_run(" in code, code  # a training snippet saves what evaluate/render need


def test_every_page_with_code_is_in_the_table_of_contents():
    listed = set(toctree_pages())
    for page in DOCS.rglob("*.md"):
        if "_build" not in page.parts and code_blocks(page.read_text()):
            assert page in listed, f"{page.relative_to(REPO_ROOT)} has code blocks but is not in docs/index.md's toctree"


def test_the_readme_is_a_front_page():
    assert len(README.splitlines()) <= 200
    for link in re.findall(r"\]\((docs/[^)#]+)", README):
        assert (REPO_ROOT / link).is_file(), f"README links to a missing page: {link}"


def reference_section() -> str:
    return (DOCS / "reference" / "configuration.md").read_text()


def test_configuration_reference_lists_every_field():
    from sb3_tempo.configs import TempoConfig
    from sb3_tempo.recipes import PPOSettings, Recipe
    from sb3_tempo.training import TempoCallback

    section = reference_section()
    listed = set(re.findall(r"^\| `(\w+)` \|", section, flags=re.M))
    expected = {f.name for f in dataclasses.fields(TempoConfig)} | {f.name for f in dataclasses.fields(PPOSettings)}
    expected |= {f.name for f in dataclasses.fields(Recipe) if f.name != "ppo"}
    expected |= {name for name in inspect.signature(TempoCallback.__init__).parameters if name != "self"}
    assert expected <= listed, f"missing from the README's configuration reference: {sorted(expected - listed)}"
    assert "clip_fraction" in section and "approx_kl" in section


def test_configuration_reference_defaults_match_the_code():
    from sb3_tempo.configs import TempoConfig
    from sb3_tempo.recipes import PAPER, PRACTICAL

    section = reference_section()
    config_table = section[section.index("| `TempoConfig` field") :].split("\n\n")[0]
    rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(\w+)` \| ([^|]*) \|", config_table, flags=re.M)}
    recipe_table = section[section.index("| recipe field") :].split("\n\n")[0]
    recipe_rows = {m.group(1): m.group(2) for m in re.finditer(r"^\| `(\w+)` \| ([^|]*) \|", recipe_table, flags=re.M)}
    for field in dataclasses.fields(TempoConfig):
        if field.name != "levels":
            assert rows[field.name] == f"`{field.default!r}`", field.name
    assert recipe_rows["n_steps"] == f"`{PAPER.ppo.n_steps!r}`" == "`2048`"
    assert recipe_rows["batch_size"] == f"`{PAPER.ppo.batch_size!r}`" and PRACTICAL.ppo.batch_size == 512
