"""Visuomotor picking (the paper's Sec. V-D): a YuMi in MuJoCo picks the red object of a cluttered scene from a
camera image, its policy adapted to four gripper lengths from five demonstrations."""

from armfleet.picking.cnn import CNNConfig, cnn_mean, init_cnn, predict_latents
from armfleet.picking.em import PickEMConfig
from armfleet.picking.experiment import PRESETS as PICKING_PRESETS
from armfleet.picking.experiment import RUN_KIND as PICKING_RUN_KIND
from armfleet.picking.experiment import PickingConfig, meta_latents, run_picking, wilson95
from armfleet.picking.ik import PoseIKConfig, grasp_motion, lift_motion, pose_ik
from armfleet.picking.robot import TEST_GRIPPERS, TOOL_Z, gripper_change, gripper_robots, picking_fleet, picking_robot
from armfleet.picking.scene import (
    Scene,
    SceneObject,
    build_model,
    build_spec,
    render_scenes,
    sample_scene,
    sample_scenes,
)
from armfleet.picking.sim import PickResult, PickSim

__all__ = [
    "CNNConfig", "PICKING_PRESETS", "PICKING_RUN_KIND", "PickEMConfig", "PickResult", "PickSim", "PickingConfig",
    "PoseIKConfig", "Scene", "SceneObject", "TEST_GRIPPERS", "TOOL_Z", "build_model", "build_spec", "cnn_mean",
    "grasp_motion", "gripper_change", "init_cnn", "lift_motion", "meta_latents", "picking_fleet", "picking_robot",
    "pose_ik", "predict_latents", "render_scenes", "run_picking", "sample_scene", "sample_scenes", "gripper_robots",
    "wilson95",
]
