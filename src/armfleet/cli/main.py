"""Entry point of the ``armfleet`` console script."""

from __future__ import annotations

import dataclasses
import sys

import tyro

from armfleet.cli import common

from armfleet.cli.adapt import Act, Adapt, ImportRobot, Models, Simulate
from armfleet.cli.generate import Generate
from armfleet.cli.reproduce import Reproduce
from armfleet.cli.train import MetaTrain, TrainPolicy, TrainVAE
from armfleet.errors import ArmfleetError

COMMANDS = {"generate": Generate, "train-vae": TrainVAE, "train-policy": TrainPolicy, "meta-train": MetaTrain,
            "reproduce": Reproduce, "adapt": Adapt, "act": Act, "simulate": Simulate, "models": Models}


ROBOTS = {"import": ImportRobot}


@dataclasses.dataclass(frozen=True)
class RobotsHelp:
    """Robot descriptions: `armfleet robots import URDF --base-link L --tip-link L --out robot.json`."""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    common.COMMAND_LINE[:] = ["armfleet", *argv]
    try:  # parsing too: the configs validate themselves when tyro builds them
        if argv[:1] == ["robots"]:  # the one nested group; RobotsHelp only lists it in `armfleet --help`
            command = tyro.extras.subcommand_cli_from_dict(ROBOTS, args=argv[1:], prog="armfleet robots",
                                                           description="Robot descriptions.")
        else:
            command = tyro.extras.subcommand_cli_from_dict({**COMMANDS, "robots": RobotsHelp}, args=argv,
                                                           prog="armfleet")
        command.run()
    except ArmfleetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted; finished work is kept and a rerun resumes where it can", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
