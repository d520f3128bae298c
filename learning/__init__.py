"""Learning: CPD, PCA-EM, the category shape space and single-view inference, object
generation and perception, synergies, synergy IK and grasp execution (later: the GP
learner, experiments).

Public names are imported on first use, so that ``import learning.errors`` or the CLI's
``--help`` does not pull in scipy and open3d.
"""

import importlib as _importlib

#: Public name -> module that defines it.
_LAZY: dict[str, str] = {
    "canonical_model": "learning.categories",
    "glass_test_set": "learning.categories",
    "glass_training_set": "learning.categories",
    "load_category_folder": "learning.categories",
    "sphere_test_set": "learning.categories",
    "sphere_training_set": "learning.categories",
    "LearningError": "learning.errors",
    "ObjectGenerator": "learning.object_generation",
    "Part": "learning.object_generation",
    "TabletopConfig": "learning.perception",
    "observed_cloud": "learning.perception",
    "segment_tabletop": "learning.perception",
    "ModelCloudConfig": "learning.point_clouds",
    "model_point_cloud": "learning.point_clouds",
    "NonRigidCPD": "learning.cpd",
    "RigidCPD": "learning.cpd",
    "PCAEM": "learning.pca_em",
    "InferenceConfig": "learning.shape_inference",
    "infer_shape": "learning.shape_inference",
    "ShapeSpace": "learning.shape_space",
    "ShapeSpaceConfig": "learning.shape_space",
    "cross_validate": "learning.shape_cv",
    "SynergySpace": "learning.synergies",
    "SelfCollision": "learning.self_collision",
    "FingertipTarget": "learning.synergy_ik",
    "IKConfig": "learning.synergy_ik",
    "IKResult": "learning.synergy_ik",
    "SynergyIK": "learning.synergy_ik",
    "SynergyTarget": "learning.synergy_ik",
    "GraspExecutor": "learning.execution",
    "MotionLimits": "learning.execution",
    "plan_motion": "learning.execution",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(_importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'learning' has no attribute {name!r}")
