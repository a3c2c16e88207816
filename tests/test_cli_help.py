"""Every option of every subcommand explains itself; required options are required by the parser."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import cli_in_process

from armfleet.cli.main import COMMANDS, ROBOTS

ARMFLEET = str(Path(sys.executable).with_name("armfleet"))
SUBCOMMANDS = [[name] for name in COMMANDS] + [["robots", name] for name in ROBOTS]


def option_blocks(help_text: str) -> dict[str, str]:
    """--option -> its description, from tyro's help boxes (one line, or the flags then indented lines)."""
    blocks, current = {}, None
    for line in help_text.splitlines():
        body = line.strip().strip("│").rstrip()
        if not body.strip() or body.strip().startswith(("╭", "╰", "(required)")):
            current = None if body.strip().startswith(("╭", "╰")) else current
            continue
        m = re.match(r"\s?(-{1,2}[\w-]+(?:, -{1,2}[\w-]+)*)(?: (\S+(?: \S+)*?))?(?:\s{2,}(.*))?$", body)
        if m and body.startswith((" -", "-")):
            current = m.group(1).split(",")[0]
            blocks[current] = m.group(3) or ""
        elif current is not None:
            blocks[current] += " " + body.strip()
    return blocks


@pytest.mark.parametrize("sub", SUBCOMMANDS, ids=" ".join)
def test_every_option_has_a_description(sub, monkeypatch):
    # in this process (the parser is the installed script's: test_required_options_are_required runs that)
    monkeypatch.setenv("COLUMNS", "250")
    run = cli_in_process(*sub, "--help")
    assert run.returncode == 0, run.stderr
    blocks = option_blocks(run.stdout)
    assert blocks, run.stdout
    missing = []
    for option, text in blocks.items():
        if option in ("-h", "--help"):
            continue
        words = re.sub(r"\((default: [^)]*|required)\)", "", text).strip()
        if len(words) < 3:
            missing.append(option)
    assert not missing, f"armfleet {' '.join(sub)}: no description for {missing}"
    assert "{None}" not in run.stdout, "parser notation in the help"


def test_required_options_are_required():
    run = subprocess.run([ARMFLEET, "robots", "import", "x.urdf"], capture_output=True, text=True)
    assert run.returncode != 0 and "--base-link" in run.stderr


def test_presets_say_their_size_and_time(monkeypatch):
    monkeypatch.setenv("COLUMNS", "250")
    run = cli_in_process("reproduce", "--help")
    text = " ".join(run.stdout.split())
    assert re.search(r"quick: .*robots.*min", text) and re.search(r"paper: .*400 robots.*min", text)


def test_compilation_cache_entries_without_access_time_are_repaired(tmp_path):
    """An entry written without a size limit (no -atime file) breaks JAX 0.10's bounded cache: every later write
    fails in its eviction pass. The CLI gives such entries an access time before JAX uses the cache."""
    from jax._src.lru_cache import LRUCache

    from armfleet.cli.main import add_missing_access_times

    (tmp_path / "old-cache").write_bytes(b"x" * 10)
    cache = LRUCache(str(tmp_path), max_size=1 << 20)
    with pytest.raises(FileNotFoundError):
        cache.put("new", b"y" * 10)
    assert add_missing_access_times(tmp_path) == 1
    assert (tmp_path / "old-atime").read_bytes() == bytes(8)
    cache.put("new", b"y" * 10)
    assert cache.get("new") == b"y" * 10 and add_missing_access_times(tmp_path) == 0


def test_the_compilation_cache_is_cut_to_its_limit_least_recently_used_first(tmp_path):
    """The CLI runs JAX's cache without JAX's size limit (which rereads every entry on each write) and cuts it
    once as a command starts: the entries last used longest ago go first, until the rest fit. An entry's last
    use is its file's latest access or modification, or a later JAX access-time record."""
    import os

    from armfleet.cli.main import trim_cache

    day = 86_400 * 10**9
    for age, name in enumerate(["e", "d", "c", "b", "a"]):  # a was used longest ago, e last
        entry = tmp_path / f"{name}-cache"
        entry.write_bytes(b"x" * 100)
        os.utime(entry, ns=(10**18 - age * day, 10**18 - age * day))
    (tmp_path / "a-atime").write_bytes((10**18).to_bytes(8, "little"))  # a bounded run's record: a used just now
    (tmp_path / "b-atime").write_bytes(bytes(8))  # a repaired entry's record (0) leaves b's file times
    assert trim_cache(tmp_path, 500) == 0  # it fits: nothing goes
    assert trim_cache(tmp_path, 250) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-atime", "a-cache", "e-cache"]
    assert trim_cache(tmp_path / "missing", 0) == 0


def test_reproduce_ablation_option_none_all_or_a_list():
    from armfleet.cli.reproduce import Reproduce
    from armfleet.eval.reproduce import PAPER_ABLATION, VARIANTS

    def ablation(value):
        return Reproduce(out=Path("unused"), preset="paper", ablation=value).config().ablation

    assert ablation(None) == PAPER_ABLATION  # the preset's rows
    assert ablation("none") == () and ablation("") == ()
    assert ablation("all") == tuple(VARIANTS)
    assert ablation("ours-paper, ours-cosine") == ("ours-paper", "ours-cosine")


def test_a_reader_that_leaves_ends_the_command_quietly():
    """``armfleet --help | head -1`` where head is gone before the help is written (here the reading end is closed
    at once, while the command is still importing): no traceback, nothing on stderr, and 141 (128 + SIGPIPE, what
    a shell reports for a writer its broken pipe stopped). The script's own process: the case lives in its stdout's
    file descriptor."""
    proc = subprocess.Popen([ARMFLEET, "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait() == 141 and err == "", err[-2000:]


def test_a_broken_pipe_that_is_not_stdout_still_fails():
    """Only a closed stdout ends quietly: a BrokenPipeError from elsewhere (a worker process's pipe), with stdout a
    live pipe, is a failure, exit 1 with its traceback."""
    code = ("import sys\nfrom armfleet.cli import adapt\nfrom armfleet.cli.main import main\n"
            "def broken(self):\n    raise BrokenPipeError('a worker process pipe')\n"
            "adapt.Models.run = broken\nsys.exit(main(['models']))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 1 and "BrokenPipeError: a worker process pipe" in run.stderr, run.stderr[-2000:]
