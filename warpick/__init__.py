"""warpick: learning-based industrial bin-picking trained with an approximate physics simulator.

The public API is re-exported here and imported lazily: ``import warpick`` loads neither
trimesh, Warp, Newton, CoACD nor torch until a name that needs them is used.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    # errors
    "WarpickError": "errors",
    "MeshError": "errors",
    "MeshRepairWarning": "errors",
    "SimulatorVersionWarning": "errors",
    # mesh loading
    "Part": "mesh",
    "load_mesh": "mesh",
    "validate_mesh": "mesh",
    "load_part": "mesh",
    "load_catalog": "mesh",
    "bundled_parts": "mesh",
    "bundled_catalog": "mesh",
    "mesh_sha256": "mesh",
    "mesh_contains": "mesh",
    # approximation
    "Approximation": "approximation",
    "Method": "approximation",
    "approximate": "approximation",
    # depth camera
    "OrthoCamera": "camera",
    "PinholeCamera": "camera",
    "DepthRenderer": "camera",
    "Camera": "camera",
    "BinPose": "camera",
    "DepthNoise": "sensor",
    "HeightMap": "sensor",
    "reproject": "sensor",
    "sensor_depth_m": "sensor",
    # the bin, the proxies, the gripper, the stepped scene, piles
    "Tray": "tray",
    "Proxy": "proxy",
    "proxy_shapes": "proxy",
    "Gripper": "gripper",
    "Scene": "scene",
    "SolverConfig": "scene",
    "PileConfig": "piles",
    "Pile": "piles",
    "DropMethod": "piles",
    "PileStats": "piles",
    "PileStatistics": "piles",
    "settle": "piles",
    "count_for_fill": "piles",
    # pick trials
    "Grasp": "grasps",
    "TrialConfig": "pick",
    "TrialResult": "pick",
    "TrialRunner": "pick",
    "sample_grasps": "grasps",
    # learning
    "FeatureConfig": "features",
    "GraspCNN": "model",
    "NetConfig": "model",
    "GraspDataModule": "data",
    "GraspModule": "train",
    # planner: the artefact exported from a checkpoint, then loaded and run
    "CandidateGrid": "export",
    "export_planner": "export",
    "Planner": "planner",
    # generation runs and evaluation
    "SimulateConfig": "simulate",
    "simulate_on_ray": "cluster",
    "ClosedLoopConfig": "evaluate",
    "closed_loop": "evaluate",
    "compare_policies": "metrics",
    # statistics of every report
    "wilson_interval": "stats",
    "tray_bootstrap_interval": "stats",
    "sign_test_p": "stats",
    "roc_auc": "stats",
    # policies
    "Policy": "policies",
    "View": "policies",
    "RandomPolicy": "policies",
    "TopMostPolicy": "policies",
    "GraspabilityPolicy": "policies",
    "PlannerPolicy": "policies",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'warpick' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
