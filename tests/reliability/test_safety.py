"""Safety (issue #8): what a site config says cannot run commands, cannot make a stage read or write
outside the site's raw folder and results/<site>/, cannot construct Python objects, and the deposit never
follows a symbolic link out of the site.

1. No shell: every rule runs its stage by ``script:`` (any ``shell:`` would need ``:q`` on every
   placeholder; no ``run:``), no code calls a shell (``shell=True``, ``os.system``, ``os.popen``...), and a
   tiny site whose free-text fields hold shell syntax runs (dry run of every job, then its first two rules)
   without the sentinel files that syntax would create; the text arrives in the outputs verbatim.
2. Paths: every path-bearing key of config/schema/site.schema.yaml (found by walking the schema, so a new
   key is tested without editing this file) refuses ``..``, absolute paths, links out of raw_dir, NUL bytes,
   overlong names and link loops with a ConfigError naming the file and the key path; ids refuse ``/`` and
   ``..``; every job of a dry run writes only below results/<site>/ and reads only raw_dir and that folder.
3. YAML: ``!!python`` tags end in ConfigError (scanflow's loader) or stop Snakemake before any job; no code
   loads YAML unsafely.
4. Deposit: a link inside results/<site>/ to a file or folder outside is refused, naming the link (the
   main cases are in tests/stages/test_deposit.py; here: a sibling folder with the same prefix, link loops
   and chains of relative links).
"""

import ast
import copy
import functools
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from scanflow.config import load_site
from scanflow.deposit import build_bag
from scanflow.errors import ConfigError, ScanflowError

REPO = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
SCHEMA_DIR = REPO / "config" / "schema"
SITE_SCHEMA = SCHEMA_DIR / "site.schema.yaml"
RULE_FILES = [REPO / "Snakefile"] + sorted((REPO / "stages" / "rules").glob("*.smk"))
CODE_FILES = sorted(p for d in ("scanflow", "stages", "drivers", "simulator") for p in (REPO / d).rglob("*.py")
                    if "__pycache__" not in p.parts)  # fmt: skip
LOG_DRIVERS = {"wheels": "wheels", "imu": "imu", "stops": "scan-stops", "head_angles": "head-angles",
               "tracking": "tracking", "markers": "markers"}  # fmt: skip


def snakemake(workdir: Path, configfile: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([SNAKEMAKE, "-s", str(REPO / "Snakefile"), "--directory", str(workdir), "--configfile",
                           str(configfile), *args], capture_output=True, text=True)  # fmt: skip


def key_path(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


# ------------------------------------------------------------------------------------------ 1. no shell

# A payload per shell mechanism, each creating its own sentinel file if any shell ever sees it.
def hostile_text(sentinels: Path) -> str:
    s = {k: sentinels / f"pwned-{k}" for k in ("subst", "backtick", "semicolon", "squote", "dquote", "newline",
                                                  "and", "pipe", "redirect")}  # fmt: skip
    return (f"Room $(touch {s['subst']}) `touch {s['backtick']}` x; touch {s['semicolon']}; "
            f"it's' ; touch {s['squote']} ; ' \" ; touch {s['dquote']} ; \"\ntouch {s['newline']}\n"
            f"&& touch {s['and']} | touch {s['pipe']} > {s['redirect']} %s %(x)s $HOME "
            "<script>alert(1)</script> \\ \\n")  # fmt: skip


FREE_TEXT_SITE = ("name", "monument", "location", "operator", "organisation", "licence", "description")
FREE_TEXT_INSTRUMENT = ("make", "model", "serial", "notes")


def hostile_tiny(root: Path) -> tuple[Path, str]:
    """config/sites/tiny.yaml with every free-text field set to the hostile text."""
    cfg = yaml.safe_load((REPO / "config" / "sites" / "tiny.yaml").read_text())
    text = hostile_text(root / "sentinels")
    cfg["site"].update({k: text for k in FREE_TEXT_SITE})
    for instrument in cfg["site"]["instruments"].values():
        instrument.update({k: text for k in FREE_TEXT_INSTRUMENT})
    (root / "sentinels").mkdir(parents=True)
    path = root / "cfg" / "tiny.yaml"
    path.parent.mkdir()
    path.write_text(yaml.safe_dump(cfg, sort_keys=False, allow_unicode=True))
    return path, text


def sentinels_made(root: Path) -> list[str]:
    """Any sentinel, where the payload named it or relative to wherever a shell would have run."""
    return sorted(str(p) for p in root.rglob("pwned-*")) + sorted(str(p) for p in Path.cwd().glob("pwned-*"))


SHELL_DIRECTIVE = re.compile(r"^(\s*)(shell|run)\s*:(.*)$")
PLACEHOLDER = re.compile(r"(?<!\{)\{([^{}]*)\}(?!\})")


def shell_problems(text: str, name: str = "<rules>") -> list[str]:
    """Rule directives that could hand a config value to a shell: every ``run:``, a ``shell:`` with a
    placeholder that lacks ``:q``, a ``shell(...)`` call, a script path built from placeholders."""
    problems, lines = [], text.splitlines()
    for i, line in enumerate(lines):
        m = SHELL_DIRECTIVE.match(line)
        if m and m.group(2) == "run":
            problems.append(f"{name}:{i + 1}: run: (Python in the rule, use script:)")
        elif m:
            body, j = m.group(3), i + 1  # the command: the rest of the line and the lines indented deeper
            while j < len(lines) and (not lines[j].strip() or len(lines[j]) - len(lines[j].lstrip()) > len(m.group(1))):
                body += "\n" + lines[j]
                j += 1
            for ph in PLACEHOLDER.findall(body.replace("{{", "").replace("}}", "")):
                if not ph.endswith(":q"):
                    problems.append(f"{name}:{i + 1}: shell placeholder {{{ph}}} without :q")
        if re.search(r"\bshell\s*\(|\bos\.system\b|\bos\.popen\b|\bsubprocess\b|shell\s*=\s*True", line):
            problems.append(f"{name}:{i + 1}: {line.strip()}")
        s = re.match(r"^\s*script\s*:\s*(.*)$", line)
        if s:
            target = s.group(1).strip() or next((x.strip() for x in lines[i + 1:] if x.strip()), "")
            if not re.match(r"^([\"'])[^\"'{}]+\1,?$", target):
                problems.append(f"{name}:{i + 1}: script path is not a constant string: {target}")
    return problems


SHELL_CALLS = {("os", "system"), ("os", "popen"), ("os", "execl"), ("os", "execlp"), ("os", "execv"), ("os", "execvp"),
               ("os", "execve"), ("os", "spawnl"), ("os", "spawnlp"), ("os", "posix_spawn"), ("pty", "spawn"),
               ("subprocess", "getoutput"), ("subprocess", "getstatusoutput"),
               ("asyncio", "create_subprocess_shell")}  # fmt: skip


@functools.lru_cache(maxsize=None)
def parse(source: str) -> ast.Module:
    return ast.parse(source)


def code_problems(source: str, name: str = "<code>") -> list[str]:
    """Calls that run a shell or a program: the shell functions above (also imported by name), any call
    with ``shell=`` other than ``False``, and ``eval``/``exec``."""
    tree, problems, imported, modules = parse(source), [], {}, {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules.update({alias.asname or alias.name: alias.name for alias in node.names})
        if isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                if (node.module, alias.name) in SHELL_CALLS:
                    imported[alias.asname or alias.name] = f"{node.module}.{alias.name}"
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        func, what = node.func, None
        name_of = getattr(func.value, "id", None) if isinstance(func, ast.Attribute) else None
        name_of = modules.get(name_of, name_of)
        if name_of and (name_of, func.attr) in SHELL_CALLS:
            what = f"{name_of}.{func.attr}"
        elif isinstance(func, ast.Attribute) and func.attr in {n for _, n in SHELL_CALLS if _ == "os"} and (
                isinstance(func.value, ast.Call) and getattr(func.value.func, "id", None) == "__import__"):
            what = f"__import__(...).{func.attr}"
        elif isinstance(func, ast.Name) and func.id in imported:
            what = imported[func.id]
        elif isinstance(func, ast.Name) and func.id in ("eval", "exec"):
            what = func.id
        for kw in node.keywords:
            if kw.arg == "shell" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                what = "shell=" + ast.unparse(kw.value)
        if what:
            problems.append(f"{name}:{node.lineno}: {what}")
    return problems


def test_rule_files_use_script_and_no_shell():
    problems = [p for f in RULE_FILES for p in shell_problems(f.read_text(), f.relative_to(REPO).as_posix())]
    assert problems == []
    scripts = sum(len(re.findall(r"^\s*script\s*:", f.read_text(), re.M)) for f in RULE_FILES)
    rules = sum(len(re.findall(r"^\s*rule\s+\w+\s*:", f.read_text(), re.M)) for f in RULE_FILES)
    assert scripts == rules - 1, "every rule but `all` runs its stage by script:"  # `all` only collects targets


def test_the_rule_checker_finds_what_it_must():
    bad = ('rule a:\n    output: "x"\n    shell:\n        "echo {params.name} > {output:q}"\n'
           'rule b:\n    shell: "tar {input:q} {{literal}} {wildcards.scan}"\n'
           'rule c:\n    run:\n        print(1)\nrule d:\n    script: f"../{config[\'x\']}.py"\n'
           'onsuccess:\n    shell("mail {config[site][name]}")\n')
    found = shell_problems(bad)
    assert [p.split(": ", 1)[1] for p in found] == [
        "shell placeholder {params.name} without :q", "shell placeholder {wildcards.scan} without :q",
        "run: (Python in the rule, use script:)", 'script path is not a constant string: f"../{config[\'x\']}.py"',
        'shell("mail {config[site][name]}")']  # fmt: skip
    assert shell_problems('rule a:\n    shell: "echo {params.name:q} {{x}}"\n    script: "../a.py"\n') == []


def test_no_code_calls_a_shell():
    assert len(CODE_FILES) > 50
    problems = [p for f in CODE_FILES for p in code_problems(f.read_text(), f.relative_to(REPO).as_posix())]
    assert problems == []


def test_the_code_checker_finds_what_it_must():
    bad = ("import os, subprocess\nfrom os import system as s\nos.system('x')\nos.popen('x')\ns('x')\n"
           "subprocess.run('x', shell=True)\nsubprocess.Popen(['x'], shell=flag)\neval('1')\n"
           "__import__('os').system('x')\nsubprocess.run(['ls'], shell=False)\nimport os as o\no.popen('x')\n")
    assert [p.split(": ", 1)[1] for p in code_problems(bad)] == [
        "os.system", "os.popen", "os.system", "shell=True", "shell=flag", "eval", "__import__(...).system", "os.popen"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A dry run of the tiny site whose free-text fields hold shell syntax, then a real run of its first
    two rules (simulate, and import_scan, whose params carry the instrument's text); the whole pipeline would
    take 30-90 s on this machine."""
    root = tmp_path_factory.mktemp("hostile-tiny")
    config, text = hostile_tiny(root)
    work = root / "work"
    dry = snakemake(work, config, "--dry-run", "--printshellcmds")
    dry_made = sentinels_made(root)
    run = snakemake(work, config, "--cores", "2", "results/tiny/import/scan000.json")
    return {"root": root, "config": config, "text": text, "work": work, "dry": dry, "dry_made": dry_made,
            "run": run, "results": work / "results" / "tiny"}  # fmt: skip


@pytest.mark.workflow
def test_shell_syntax_in_free_text_never_reaches_a_shell(tiny_run):
    dry, run, text = tiny_run["dry"], tiny_run["run"], tiny_run["text"]
    assert dry.returncode == 0, (dry.stdout + dry.stderr)[-3000:]
    assert tiny_run["dry_made"] == []
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    assert sentinels_made(tiny_run["root"]) == []
    assert sorted(p.name for p in tiny_run["work"].iterdir()) == [".snakemake", "results"]
    assert sorted(p.name for p in (tiny_run["work"] / "results").iterdir()) == ["tiny"]
    # the text reached the stage verbatim (so the test exercised the path): the import summary's sensor
    sensor = json.loads((tiny_run["results"] / "import" / "scan000.json").read_text())["sensor"]
    assert {k: sensor[k] for k in FREE_TEXT_INSTRUMENT} == {k: text for k in FREE_TEXT_INSTRUMENT}


@pytest.mark.workflow
def test_braces_in_free_text_are_plain_text(tmp_path):
    config, _ = hostile_tiny(tmp_path)
    cfg = yaml.safe_load(config.read_text())
    cfg["site"]["name"] = "Villa {input} {wildcards} {config[site]}"
    config.write_text(yaml.safe_dump(cfg, sort_keys=False))
    proc = snakemake(tmp_path / "work", config, "--dry-run")
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-2000:]


# ------------------------------------------------------------------------------- 2. paths stay inside

def relative_file_keys(node=None, where=(), defs=None, seen=frozenset()) -> list[tuple]:
    """Every key path of the site schema whose value is a file below raw_dir ($defs/relative_file),
    array items as index 0; local and external $refs followed."""
    if node is None:
        node = yaml.safe_load(SITE_SCHEMA.read_text())
        defs = node.get("$defs", {})
    if not isinstance(node, dict) or not node:
        return []
    out, ref = [], node.get("$ref", "")
    if ref == "#/$defs/relative_file":
        return [where]
    if ref.startswith("#/$defs/") and ref not in seen:
        out += relative_file_keys(defs[ref.rsplit("/", 1)[1]], where, defs, seen | {ref})
    elif ref and not ref.startswith("#"):
        other = yaml.safe_load((SCHEMA_DIR / ref).read_text())
        out += relative_file_keys(other, where, other.get("$defs", {}), seen)
    for key, sub in node.get("properties", {}).items():
        out += relative_file_keys(sub, where + (key,), defs, seen)
    if "items" in node:
        out += relative_file_keys(node["items"], where + (0,), defs, seen)
    for key in ("oneOf", "anyOf", "allOf"):
        for sub in node.get(key, []):
            out += relative_file_keys(sub, where, defs, seen)
    for key in ("then", "else"):
        if key in node:
            out += relative_file_keys(node[key], where, defs, seen)
    return out


PATH_KEYS = sorted({key_path(k) for k in relative_file_keys()})
PATH_NAME = re.compile(r"(^|_)(file|files|path|paths|dir|dirs|folder|directory)$")


def test_path_keys_are_all_found_and_all_relative_files():
    """The walk finds the known path keys, and no schema has a path-like key that is not a relative_file
    (raw_dir aside: absolute or $SCANFLOW_DATA/ by design)."""
    assert {"days[0].scans[0].scan.file", "days[0].scans[0].photos.files[0]", "days[0].scans[0].pose.file",
            "days[0].logs.wheels.file", "days[0].calibration[0].scan.file", "camera.intrinsics.file",
            "truth.poses.file"} <= set(PATH_KEYS)  # fmt: skip
    assert len(PATH_KEYS) >= 15

    def walk(node, where):
        if isinstance(node, dict):
            for key, sub in node.get("properties", {}).items():
                if PATH_NAME.search(key) and key != "raw_dir":
                    spec = sub.get("items", sub) if isinstance(sub, dict) else {}
                    if spec.get("$ref") != "#/$defs/relative_file":
                        bad.append(f"{where}.{key}")
            for key, sub in node.items():
                walk(sub, f"{where}.{key}")
        elif isinstance(node, list):
            for i, sub in enumerate(node):
                walk(sub, f"{where}[{i}]")

    bad = []
    for schema in sorted(SCHEMA_DIR.glob("*.schema.yaml")):
        walk(yaml.safe_load(schema.read_text()), schema.name)
    assert bad == []


def full_site(root: Path, site_id: str = "safe") -> dict:
    """A real (not simulated) site that uses every path-bearing key, raw files in ``root/raw`` (absolute
    raw_dir), plus links in raw/ that point outside it."""
    raw = root / "raw"
    names = ["scans/s0.ply", "scans/s1.ply", "scans/s0.pose", "photos/s0_p0.jpg", "calib/c0.e57", "calib/c0_p0.jpg",
             "camera/board_00.png", "camera/intrinsics.json", "camera/extrinsic.json", "truth/poses.json"]
    for name in names + [f"logs/{n}.csv" for n in LOG_DRIVERS]:
        (raw / name).parent.mkdir(parents=True, exist_ok=True)
        (raw / name).write_bytes(b"x")
    outside = root / "outside"
    outside.mkdir(exist_ok=True)
    (outside / "secret.txt").write_text("host file\n")
    for link, target in (("link_out", outside / "secret.txt"), ("link_rel", Path("..") / "outside" / "secret.txt"),
                         ("linkdir", outside), ("loop", Path("loop")), ("dangling", Path("nowhere"))):
        if not os.path.lexists(raw / link):
            (raw / link).symlink_to(target)
    return {
        "site": {"id": site_id, "name": "Safety test site"},
        "raw_dir": str(raw),
        "camera": {
            "board": {"cols": 9, "rows": 6, "square_m": 0.03},
            "intrinsic_photos": {"files": ["camera/board_00.png"], "driver": "image"},
            "intrinsics": {"file": "camera/intrinsics.json", "driver": "pjlab-intrinsic"},
            "extrinsic": {"file": "camera/extrinsic.json", "driver": "pjlab-extrinsic"},
        },
        "truth": {"poses": {"file": "truth/poses.json", "driver": "pose-json"}},
        "robot": {"wheel_diameter_m": 0.2, "counts_per_rev": 1000, "wheel_base_m": 0.5},
        "days": [{
            "id": "day1",
            "scans": [
                {"id": "s0", "scan": {"file": "scans/s0.ply", "driver": "ply"},
                 "photos": {"files": ["photos/s0_p0.jpg"]}, "pose": {"file": "scans/s0.pose", "driver": "3dtk-pose"}},
                {"id": "s1", "scan": {"file": "scans/s1.ply", "driver": "ply"}},
            ],
            "logs": {n: {"file": f"logs/{n}.csv", "driver": d} for n, d in LOG_DRIVERS.items()},
            "calibration": [{"id": "c0", "scan": {"file": "calib/c0.e57", "driver": "e57"},
                             "photos": {"files": ["calib/c0_p0.jpg"]}}],
        }],
    }  # fmt: skip


def write(root: Path, cfg: dict, name: str = "safe") -> Path:
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False, allow_unicode=True))
    return path


def error_of(path: Path) -> ConfigError | None:
    try:
        load_site(path)
    except ConfigError as e:
        return e
    return None


def set_key(cfg: dict, where: str, value) -> None:
    parts = [int(p) if p.isdigit() else p for p in re.findall(r"[^.\[\]]+", where)]
    target = cfg
    for p in parts[:-1]:
        target = target[p]
    target[parts[-1]] = value


# (value, what the message must say); the links are made by full_site
HOSTILE_PATHS = [
    ("../../etc/passwd", "without '..'"),
    ("/etc/passwd", "without '..'"),
    ("scans/../../outside/secret.txt", "without '..'"),
    ("link_out", "resolves outside raw_dir"),
    ("link_rel", "resolves outside raw_dir"),
    ("linkdir/secret.txt", "resolves outside raw_dir"),
    ("loop", ("cannot resolve", "raw file not found")),  # Python 3.13 no longer raises on a loop
    ("dangling", "raw file not found"),
    ("missing.ply", "raw file not found"),
    ("scan\x00.ply", "NUL byte"),
    ("x" * 300, "cannot resolve"),
    ("", "should be non-empty"),
]


def test_the_full_site_is_valid(tmp_path):
    """The base of the cases below: every path key present and accepted (so each refusal is the case's)."""
    cfg = full_site(tmp_path)
    for where in PATH_KEYS:
        set_key(copy.deepcopy(cfg), where, "x")  # raises if the key is not in the base config
    assert error_of(write(tmp_path, cfg)) is None


def refused(cfg: dict, tmp_path: Path, where: str, value, expected) -> str:
    """The one-line message of the ConfigError that setting ``where`` to ``value`` must give."""
    cfg = copy.deepcopy(cfg)
    set_key(cfg, where, value)
    path = write(tmp_path, cfg)
    error = error_of(path)
    assert error is not None, f"{where} = {value!r}: accepted"
    assert error.file == str(path) and error.where == where, f"{where} = {value!r}: {error}"
    assert any(e in error.what for e in ([expected] if isinstance(expected, str) else expected)), str(error)
    assert "\n" not in str(error)
    return str(error).replace(str(path), "<file>").replace(str(tmp_path), "<tmp>")


@pytest.mark.parametrize("where", PATH_KEYS)
def test_every_path_key_refuses_a_link_out_of_raw_dir(where, tmp_path):
    """Every key goes through raw_file (a link out passes any check of the name alone)."""
    refused(full_site(tmp_path), tmp_path, where, "link_out", "resolves outside raw_dir")


@pytest.mark.parametrize("value, expected", HOSTILE_PATHS, ids=[repr(v)[:30] for v, _ in HOSTILE_PATHS])
def test_hostile_paths_are_refused(value, expected, tmp_path):
    """Each hostile name on a scan file (every key goes through the same raw_file: see above)."""
    message = refused(full_site(tmp_path), tmp_path, "days[0].scans[0].scan.file", value, expected)
    print(f"| `{value[:40]!r}` | `{message}` |")  # the docs table (pytest -s)


def test_ids_cannot_name_a_path(tmp_path):
    """Ids name results/<site>/ and every per-scan file: no '/', '..', separators or a trailing newline
    (jsonschema's "$" lets one through: scanflow.config matches the whole string)."""
    base = full_site(tmp_path)
    for value in ("../x", "a/b", "..", "a\\b", "", "x\n", "a" * 65):
        refused(base, tmp_path, "site.id", value, ("does not match", "expected letters", "is too long",
                                                    "should be non-empty"))  # fmt: skip
    for where in ("days[0].id", "days[0].scans[1].id", "days[0].calibration[0].id"):
        for value in ("a/b", "x\n"):
            refused(base, tmp_path, where, value, ("does not match", "expected letters"))


def test_log_names_are_fixed(tmp_path):
    cfg = full_site(tmp_path)
    cfg["days"][0]["logs"]["../x"] = {"file": "logs/imu.csv", "driver": "imu"}
    error = error_of(write(tmp_path, cfg))
    assert error is not None and "unknown key '../x'" in error.what and error.where.startswith("days[0].logs")


def test_container_image_cannot_carry_shell_syntax(tmp_path):
    """A local image's path goes unquoted into the apptainer command Snakemake runs: refused even where the
    file exists; a docker:// name is pulled as an argument list, still held to the characters of image names."""
    sentinel = tmp_path / "pwned-image"
    image = tmp_path / "x$(id>pwned-image).sif"  # no white space: the schema's pattern lets it through
    image.write_bytes(b"")
    base = full_site(tmp_path)
    for value in (str(image), "docker://x`id>pwned-image`", "docker://x;id", "docker://x\n"):
        refused(base, tmp_path, "container_image", value, ("it reaches a shell command", "does not match"))
    plain = tmp_path / "stage.sif"
    plain.write_bytes(b"")
    for value in (str(plain), "docker://ghcr.io/scanflow/scanflow-stage:0.1.0@sha256:" + "0" * 64):
        cfg = dict(base, container_image=value)
        assert error_of(write(tmp_path, cfg)) is None, value
    assert not sentinel.exists() and not (Path.cwd() / sentinel.name).exists()


def test_raw_dir_may_be_absolute_or_in_scanflow_data(tmp_path, monkeypatch):
    cfg = full_site(tmp_path)
    assert Path(cfg["raw_dir"]).is_absolute() and error_of(write(tmp_path, cfg)) is None
    monkeypatch.setenv("SCANFLOW_DATA", str(tmp_path))
    cfg["raw_dir"] = "$SCANFLOW_DATA/raw"
    assert error_of(write(tmp_path, cfg)) is None
    for value, expected in (("raw\x00x", "NUL byte"), ("/" + "x" * 300, "cannot resolve"),
                            (str(tmp_path / "nowhere"), "raw folder not found")):  # fmt: skip
        cfg["raw_dir"] = value
        path = write(tmp_path, cfg)
        error = error_of(path)
        assert error is not None and error.file == str(path) and error.where == "raw_dir" and expected in error.what


def dry_run_jobs(text: str) -> list[dict]:
    """The jobs of ``snakemake --dry-run``'s listing: {"rule", "input", "output", "log", "benchmark"}."""
    jobs = []
    for line in text.splitlines():
        m = re.match(r"^(?:local)?rule (\w+):$", line)
        if m:
            jobs.append({"rule": m.group(1)})
        m = re.match(r"^    (input|output|log|benchmark): (.*)$", line)
        if m and jobs:
            jobs[-1][m.group(1)] = m.group(2).split(", ")
    return jobs


def check_job_paths(jobs: list[dict], site: str, raw: str | None) -> list[str]:
    bad = []
    for job in jobs:
        for kind in ("output", "log", "benchmark"):
            for p in job.get(kind, []):
                if os.path.isabs(p) or os.path.normpath(p) != p or not p.startswith(f"results/{site}/"):
                    bad.append(f"{job['rule']} {kind} {p}")
        for p in job.get("input", []):
            inside_raw = raw is not None and os.path.isabs(p) and os.path.normpath(p).startswith(raw + os.sep)
            below_results = not os.path.isabs(p) and os.path.normpath(p) == p and p.startswith(f"results/{site}/")
            if not (inside_raw or below_results):
                bad.append(f"{job['rule']} input {p}")
    return bad


@pytest.mark.workflow
def test_tiny_jobs_write_only_below_results_site(tiny_run):
    jobs = dry_run_jobs(tiny_run["dry"].stdout + tiny_run["dry"].stderr)
    total = int(re.search(r"^total\s+(\d+)$", tiny_run["dry"].stdout + tiny_run["dry"].stderr, re.M).group(1))
    assert len(jobs) == total > 20
    assert all("output" in j for j in jobs if j["rule"] != "all")
    assert check_job_paths(jobs, "tiny", None) == []


@pytest.mark.workflow
def test_real_site_jobs_read_raw_dir_and_write_only_below_results_site(tmp_path):
    cfg = full_site(tmp_path)
    proc = snakemake(tmp_path / "work", write(tmp_path, cfg), "--dry-run")
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    jobs = dry_run_jobs(proc.stdout + proc.stderr)
    assert len(jobs) > 20 and {"import_scan", "import_logs", "evaluate", "deposit"} <= {j["rule"] for j in jobs}
    assert check_job_paths(jobs, "safe", cfg["raw_dir"]) == []
    assert any(p.startswith(cfg["raw_dir"]) for j in jobs for p in j.get("input", []))  # the raw files were seen


@pytest.mark.workflow
def test_snakemake_stops_on_a_hostile_path_before_any_job(tmp_path):
    cfg = full_site(tmp_path)
    cfg["truth"]["poses"]["file"] = "../../etc/passwd"
    path = write(tmp_path, cfg)
    proc = snakemake(tmp_path / "work", path, "--dry-run")
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "Job stats" not in out and "Traceback" not in out, out[-3000:]
    assert f"scanflow: {path}: truth.poses.file: expected a path relative to raw_dir without '..'" in out


# ------------------------------------------------------------------------------------------------ 3. YAML

PYTHON_TAGS = {
    "apply at the top": "!!python/object/apply:os.system ['touch {s}']\n",
    "apply in a value": "site: {{id: safe, name: !!python/object/apply:os.system ['touch {s}']}}\n",
    "new": "site: !!python/object/new:os.system ['touch {s}']\n",
    "object": "site: !!python/object:os.system {{}}\n",
    "name": "site: {{id: safe, name: !!python/name:os.system}}\nraw_dir: x\ndays: []\n",
    "module": "site: !!python/module:os\n",
    "tuple": "site: {{id: safe, name: !!python/tuple [a, b]}}\nraw_dir: x\ndays: []\n",
    "subprocess": "x: !!python/object/apply:subprocess.check_output [['touch', '{s}']]\n",
}


@pytest.mark.parametrize("label", sorted(PYTHON_TAGS))
def test_python_tags_are_refused_by_the_loader(label, tmp_path):
    sentinel = tmp_path / "pwned-yaml"
    path = tmp_path / "safe.yaml"
    path.write_text(PYTHON_TAGS[label].format(s=sentinel))
    error = error_of(path)
    assert error is not None and error.file == str(path) and "not valid YAML" in error.what, error
    assert not sentinel.exists()


@pytest.mark.workflow
def test_python_tags_stop_snakemake_before_any_job(tmp_path):
    """Snakemake reads --configfile itself (YTE on PyYAML's FullLoader): object/apply is refused there,
    and python/name (which FullLoader builds) is refused by scanflow's validation before any job."""
    sentinel = tmp_path / "pwned-yaml"
    for label in ("apply in a value", "name"):
        path = tmp_path / "safe.yaml"
        path.write_text(PYTHON_TAGS[label].format(s=sentinel))
        proc = snakemake(tmp_path / "work", path, "--dry-run")
        out = proc.stdout + proc.stderr
        assert proc.returncode != 0 and "Job stats" not in out, out[-2000:]
        assert not sentinel.exists(), label


def yte_site(tmp_path) -> tuple[Path, Path]:
    """A site file that is a YTE template whose expression would create a sentinel; (file, sentinel)."""
    sentinel = tmp_path / "pwned-yte"
    cfg = full_site(tmp_path)
    text = "__use_yte__: true\n" + yaml.safe_dump(cfg, sort_keys=False).replace(
        "name: Safety test site", f"name: ?__import__('os').system('touch {sentinel}') or 'x'")
    path = tmp_path / "safe.yaml"
    path.write_text(text)
    return path, sentinel


def test_make_run_checks_the_site_file_with_the_safe_loader_before_snakemake(tmp_path):
    path, sentinel = yte_site(tmp_path)
    assert error_of(path) is not None and not sentinel.exists()  # scanflow's own loader: refused, no code run
    proc = subprocess.run([sys.executable, "-m", "scanflow.config", str(path)], capture_output=True, text=True, cwd=REPO)
    assert proc.returncode == 2 and f"scanflow: {path}: __use_yte__: unknown key" in proc.stderr, proc.stderr
    assert not sentinel.exists()
    # `make run` runs that check, and Snakemake only after it (make stops at the first failing command)
    # (also for a site file kept elsewhere, `make run CONFIG=<path>`)
    for arg, named in (("SITE=tiny", "config/sites/tiny.yaml"), (f"CONFIG={path}", str(path))):
        plan = subprocess.run(["make", "-n", "--no-print-directory", "run", arg], capture_output=True, text=True,
                              cwd=REPO).stdout.replace('"', "").splitlines()  # fmt: skip
        check = next(i for i, line in enumerate(plan) if f"-m scanflow.config {named}" in line)
        run = next(i for i, line in enumerate(plan) if f"snakemake --configfile {named}" in line)
        assert check < run


@pytest.mark.workflow
@pytest.mark.xfail(strict=True, reason="Snakemake itself renders a --configfile with `__use_yte__: true` as a YTE "
                   "template (Python expressions) before the workflow runs: only `make run` (its check first) is safe "
                   "with a site file from elsewhere; a direct `snakemake --configfile` is not")  # fmt: skip
def test_yte_template_given_to_snakemake_directly_runs_no_code(tmp_path):
    path, sentinel = yte_site(tmp_path)
    snakemake(tmp_path / "work", path, "--dry-run")
    assert not sentinel.exists()


UNSAFE_YAML = {"unsafe_load", "full_load", "unsafe_load_all", "full_load_all", "load", "load_all",
               "FullLoader", "UnsafeLoader", "Loader", "CLoader", "CFullLoader", "CUnsafeLoader"}  # fmt: skip


def yaml_problems(source: str, name: str = "<code>") -> list[str]:
    """Uses of PyYAML other than safe_load/safe_dump/SafeLoader (and ruamel's round-trip/unsafe types)."""
    problems = []
    for node in ast.walk(parse(source)):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "yaml" \
                and node.attr in UNSAFE_YAML:
            problems.append(f"{name}:{node.lineno}: yaml.{node.attr}")
        if isinstance(node, ast.ImportFrom) and node.module == "yaml":
            problems += [f"{name}:{node.lineno}: from yaml import {a.name}" for a in node.names
                         if a.name in UNSAFE_YAML]
        if isinstance(node, (ast.Import, ast.ImportFrom)) and "ruamel" in ast.unparse(node):
            problems.append(f"{name}:{node.lineno}: ruamel")
    return problems


def test_no_code_loads_yaml_unsafely():
    problems = [p for f in CODE_FILES for p in yaml_problems(f.read_text(), f.relative_to(REPO).as_posix())]
    unsafe = re.compile(r"yaml\.(?:load|unsafe_load|full_load)\w*\(|FullLoader|UnsafeLoader")
    problems += [f"{f.name}: {m}" for f in RULE_FILES for m in unsafe.findall(f.read_text())]
    assert problems == []
    bad = ("import yaml\nfrom yaml import FullLoader\nyaml.load(t, Loader=yaml.Loader)\nyaml.unsafe_load(t)\n"
           "yaml.safe_load(t)\n")
    assert sorted(p.split(": ", 1)[1] for p in yaml_problems(bad)) == [
        "from yaml import FullLoader", "yaml.Loader", "yaml.load", "yaml.unsafe_load"]


# --------------------------------------------------------------------------------------------- 4. deposit

INFO = {"Source-Organization": "scanflow tests", "Bagging-Date": "2026-05-06"}


def test_deposit_refuses_a_sibling_folder_with_the_same_prefix(tmp_path):
    site, other = tmp_path / "results" / "site", tmp_path / "results" / "site-other"
    (site / "export").mkdir(parents=True)
    other.mkdir()
    (other / "poses.json").write_text("{}\n")
    link = site / "export" / "poses.json"
    link.symlink_to(other / "poses.json")
    with pytest.raises(ScanflowError) as e:
        build_bag(tmp_path / "deposit", [(site / "export", "export")], {}, INFO, allowed_roots=[site])
    assert e.value.file == str(link) and "outside the folders the deposit may read" in str(e.value)
    assert not (tmp_path / "deposit").exists()


def test_deposit_refuses_link_loops_and_chains_out(tmp_path):
    site = tmp_path / "results" / "site"
    (site / "export").mkdir(parents=True)
    (site / "export" / "up").symlink_to(site, target_is_directory=True)  # a folder that contains itself
    with pytest.raises(ScanflowError, match="loop"):
        build_bag(tmp_path / "deposit", [(site / "export", "export")], {}, INFO, allowed_roots=[site])
    (site / "export" / "up").unlink()
    (tmp_path / "secret.txt").write_text("host file\n")
    (site / "export" / "b").symlink_to(Path("..") / ".." / ".." / "secret.txt")  # relative, via a second link
    (site / "export" / "a").symlink_to("b")
    with pytest.raises(ScanflowError) as e:
        build_bag(tmp_path / "deposit", [(site / "export", "export")], {}, INFO, allowed_roots=[site])
    assert e.value.file == str(site / "export" / "a") and str(tmp_path / "secret.txt") in str(e.value)
