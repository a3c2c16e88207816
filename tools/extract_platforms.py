"""Extract the nominal kinematics of armfleet's four platforms from their official URDFs.

Reads the robot descriptions shipped in the PyPI packages ``rtb-data==1.1.0`` (YuMi, Kinova Gen3) and
``example-robot-data==6.0.0`` (Panda, Baxter), folds the fixed joints of each base-to-tip chain into the next
actuated joint's origin, and writes ``src/armfleet/robots/platforms.json``. Both packages are in the ``test``
extra; armfleet itself never reads them at run time.

Usage::

    pip install -e '.[test]'
    python tools/extract_platforms.py            # rewrites the data file
    python tools/extract_platforms.py --check    # exits 1 if the data file differs from the URDFs
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from armfleet.robots.urdf import chain_from_urdf, find_package_urdf

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "src" / "armfleet" / "robots" / "platforms.json"

#: name -> (package, path inside site-packages, base link, tip link, licence, upstream project)
SOURCES = {
    "yumi": ("rtb-data==1.1.0", "rtbdata/xacro/yumi_description/urdf/yumi.urdf", "yumi_body", "yumi_link_7_r",
             "BSD-2-Clause", "ABB YuMi description (OrebroUniversity/yumi), via Robotics Toolbox data"),
    "gen3": ("rtb-data==1.1.0", "rtbdata/xacro/kortex_description/arms/gen3/7dof/urdf/GEN3_URDF_V12.urdf",
             "base_link", "EndEffector_Link",
             "BSD-3-Clause", "Kinova ros_kortex kortex_description, via Robotics Toolbox data"),
    "panda": ("example-robot-data==6.0.0",
              "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf",
              "panda_link0", "panda_link8", "Apache-2.0", "franka_ros franka_description, via example-robot-data"),
    "baxter": ("example-robot-data==6.0.0",
               "cmeel.prefix/share/example-robot-data/robots/baxter_description/urdf/baxter.urdf",
               "base", "right_hand_link", "BSD-3-Clause",
               "Rethink Robotics baxter_common baxter_description, via example-robot-data"),
}


def extract() -> dict:
    out = {}
    for name, (package, rel, base, tip, licence, upstream) in SOURCES.items():
        chain = chain_from_urdf(find_package_urdf(rel), base_link=base, tip_link=tip)
        out[name] = {
            "source": {"package": package, "path": rel, "license": licence, "upstream": upstream},
            **chain,
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare instead of writing")
    args = parser.parse_args()
    data = extract()
    if args.check:
        current = json.loads(OUT.read_text())
        for name in data:
            for key in ("xyz", "rpy", "axis", "lower", "upper", "velocity"):
                a = np.array([j[key] for j in data[name]["joints"]])
                b = np.array([j[key] for j in current[name]["joints"]])
                if not np.allclose(a, b, atol=1e-12):
                    print(f"{name}: {key} differs from the URDF", file=sys.stderr)
                    return 1
        print("platforms.json matches the official URDFs")
        return 0
    tmp = OUT.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
