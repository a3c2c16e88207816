"""Every option of every subcommand explains itself; required options are required by the parser."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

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
def test_every_option_has_a_description(sub):
    run = subprocess.run([ARMFLEET, *sub, "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "250"})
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


def test_presets_say_their_size_and_time():
    run = subprocess.run([ARMFLEET, "reproduce", "--help"], capture_output=True, text=True,
                         env={**os.environ, "COLUMNS": "250"})
    text = " ".join(run.stdout.split())
    assert re.search(r"quick: .*robots.*min", text) and re.search(r"paper: .*400 robots.*min", text)
