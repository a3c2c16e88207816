"""Adapting where the robot description is wrong: a Panda whose real tool is 2 cm longer and whose link 4 is 5%
longer than its description says. Five demonstrations on the real kinematics (with measured end positions);
the adapted policy's true reach over 40 held-out goals, against IK on the (wrong) description, both measured on
the real robot. Repeated over several draws of the demonstrations (the model is fixed: the spread is over
demonstration sets, not trainings).

Usage: python benchmarks/wrong_description.py [--model paper-b-blr] [--draws 5]
"""

import argparse

import jax
import numpy as np

from armfleet.policy.act import ActConfig, plan_actions
from armfleet.policy.adapted import AdaptedPolicy, adapt_robot, load_model
from armfleet.robots import load, solve_ik


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", default="paper-b-blr")
    parser.add_argument("--draws", type=int, default=5)
    args = parser.parse_args()
    nominal = load("panda")
    origin = nominal.origin_xyz.copy()
    origin[4] *= 1.05
    real = nominal.replace(origin_xyz=origin, tip_xyz=nominal.tip_xyz * (1 + 0.02 / np.linalg.norm(nominal.tip_xyz)))
    model = load_model(args.model)
    center, half = model.box
    goals = center + np.array(jax.random.uniform(jax.random.PRNGKey(100), (40, 3), minval=-1, maxval=1)) * half
    q_nominal, _ = solve_ik([nominal], goals, key=jax.random.PRNGKey(0))
    ik_nominal = np.linalg.norm(real.fk(q_nominal[0]) - goals, axis=-1).mean()
    adapted, refined, calibrated_ik, cv = [], [], [], []
    for draw in range(args.draws):
        key = jax.random.PRNGKey(draw)
        demo_goals = center + np.array(jax.random.uniform(key, (5, 3), minval=-1, maxval=1)) * half * 0.8
        q_real, _ = solve_ik([real], demo_goals, key=key)
        s = np.arange(1, 15) / 14
        s = (s**3 * (10 - 15 * s + 6 * s * s))[:, None]
        demos = np.stack([real.home + s * (q - real.home) for q in q_real[0]])
        states, summary, robot = adapt_robot(model, nominal, demos, real.fk(demos[:, -1]), key=key)
        policy = AdaptedPolicy(robot, model.method, model.params, states, model.policy, model.box)
        plan = plan_actions(policy, goals, ActConfig(max_error=10.0, refine=False))
        reach = np.linalg.norm(real.fk(plan.commands[:, -1]) - goals, axis=-1)
        adapted.append(reach.mean())
        plan_refined = plan_actions(policy, goals, ActConfig(max_error=10.0))  # act's default: end refinement
        refined.append(np.linalg.norm(real.fk(plan_refined.commands[:, -1]) - goals, axis=-1).mean())
        # the engineer's reference: the same 5 measured end positions calibrate the tool point, then IK
        q_cal, _ = solve_ik([robot], goals, key=key)
        calibrated_ik.append(np.linalg.norm(real.fk(q_cal[0]) - goals, axis=-1).mean())
        print(f"draw {draw}: adapted {100 * reach.mean():.2f} cm, refined {100 * refined[-1]:.2f} cm, IK on the "
              f"calibrated description "
              f"{100 * calibrated_ik[-1]:.2f} cm (tool offset found "
              f"{np.round(summary['description']['tool_offset_m'], 4).tolist()} m), refused {len(plan.refused)}, "
              f"adapt's cross-validated estimate {100 * summary['cv_end_error_m']:.2f} cm")
        cv.append(summary["cv_end_error_m"])
    cv = np.array(cv)
    print(f"adapt's cross-validated estimate (each demonstration from the other 4), mean over the draws: "
          f"{100 * cv.mean():.2f} cm (draws {100 * cv.min():.2f} .. {100 * cv.max():.2f})")
    for name, v in (("adapted policy", adapted), ("adapted policy with act's end refinement", refined),
                    ("IK on the tool-calibrated description", calibrated_ik)):
        v = np.array(v)
        print(f"true reach, mean over 40 goals: {name} {100 * v.mean():.2f} cm (draws {100 * v.min():.2f} .. "
              f"{100 * v.max():.2f})")
    print(f"true reach, mean over 40 goals: IK on the description {100 * ik_nominal:.2f} cm")


if __name__ == "__main__":
    main()
