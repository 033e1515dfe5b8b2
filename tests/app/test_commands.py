"""One module per subcommand (issue 31): suspflow.commands finds them, a new one is one new file."""

import subprocess
import sys

from app_cli import ROOT

NEW = '''
NAME = "hello"
RANK = 25
HELP = "say hello"
DESCRIPTION = "Say hello to a name, a command that exists only in this test's folder of commands."


def add_arguments(s):
    s.add_argument("who")
    s.add_argument("-q", "--quiet", action="store_true")


def run(args):
    if args.who == "nobody":
        from suspflow.commands._common import UsageError

        raise UsageError("hello nobody: allowed: a name")
    print(f"hello {args.who}")
    return 0
'''

RUN = """
import sys
import suspflow.commands as c
c.__path__.append(sys.argv[1])
from suspflow.cli import COMMANDS, main
print(",".join(COMMANDS))
sys.exit(main(sys.argv[2:]))
"""


def test_every_module_is_a_command_in_the_help_order():
    from suspflow import cli
    from suspflow.commands import registered

    assert cli.COMMANDS == ("run", "check", "forward", "simulate", "ensemble", "recover", "flux", "calibrate",
                            "learn", "predict", "import", "export", "plot")
    for name, mod in registered().items():
        assert getattr(cli, f"cmd_{name}") is mod.run and len(mod.DESCRIPTION) > 60


def test_a_new_command_is_one_new_file(tmp_path):
    (tmp_path / "hello.py").write_text(NEW)
    p = subprocess.run([sys.executable, "-c", RUN, str(tmp_path), "hello", "world"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    names, said = p.stdout.splitlines()
    assert names.split(",")[:4] == ["run", "check", "hello", "forward"] and said == "hello world"
    p = subprocess.run([sys.executable, "-c", RUN, str(tmp_path), "hello", "nobody"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and p.stderr == "suspflow: error: hello nobody: allowed: a name\n"
    p = subprocess.run([sys.executable, "-c", RUN, str(tmp_path), "hello", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and "Say hello to a name" in p.stdout


def test_the_readme_lists_every_command():
    text = (ROOT / "README.md").read_text()
    block = text[text.index("## Command line"):]
    block = block[:block.index("```", block.index("```") + 3)]
    from suspflow.cli import COMMANDS

    for name in COMMANDS:
        assert f"\nsuspflow {name} " in block, name


SCENE = """[channel]
H_y = 40.0

[suspension]
kind = "monodisperse"
phi_B = 0.4

[data]
source = "manufactured"
kind = "mono"
ny = 21
ngamma = 11

[recover]
method = "gnn"
device = "cuda"
"""


def test_a_scene_on_cuda_without_a_cuda_device_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    """Issue 31: the CUDA check was made for --device only; a scene failed late, in the GNN."""
    import torch

    from app_cli import run_cli

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    (tmp_path / "s.toml").write_text(SCENE)
    code, out, err = run_cli(["check", tmp_path / "s.toml"], capsys)
    assert code == 2 and err == (f"suspflow: error: {tmp_path / 's.toml'}: [recover] device = \"cuda\": no CUDA "
                                 "device is available here; allowed: \"cpu\"\n")
    (tmp_path / "l.toml").write_text(SCENE.replace("[recover]\nmethod = \"gnn\"", "[learn]"))
    code, out, err = run_cli(["run", tmp_path / "l.toml", "-o", tmp_path / "out"], capsys)
    assert code == 2 and "[learn] device = \"cuda\": no CUDA device is available here" in err
    assert not (tmp_path / "out").exists()
    code, out, err = run_cli(["learn", "mor", tmp_path / "s.toml", "-o", tmp_path / "m.pt", "--device", "cuda"], capsys)
    assert code == 2 and err == "suspflow: error: --device cuda: no CUDA device is available here; allowed: cpu\n"


def test_a_closed_stdout_pipe_is_no_error_message(tmp_path):
    """`suspflow --help | head -1` printed 'suspflow: error: Broken pipe; allowed: a writable path ...'."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    exe = shutil.which("suspflow", path=str(Path(sys.executable).parent)) or "suspflow"
    root = Path(__file__).resolve().parents[2]
    for cmd in (f"{exe} --help | head -1", f"{exe} check {root}/cases/quickstart.toml | head -c 0",
                f"{exe} run --help | head -c 5"):
        run = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], capture_output=True, text=True,
                             cwd=tmp_path, timeout=120)
        assert run.stderr == "", (cmd, run.stderr)
        assert run.returncode in (0, 141), (cmd, run.returncode)
    assert list(tmp_path.iterdir()) == []
