"""The operator's hand drawn: a URDF from the U-HEx finger dimensions, animated in replay."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

from hardware import uhex
from hardware.uhex_kinematics import UHexConfig
from recordings.operator_view import operator_urdf, plane_link


def test_urdf_has_the_14_exo_joints_and_the_configured_phalanx_lengths():
    config = UHexConfig()
    longer = dataclasses.replace(config.fingers["Index"], proximal_length_m=0.052, middle_length_m=0.031)
    changed = dataclasses.replace(config, fingers={**config.fingers, "Index": longer})
    for cfg, urdf in ((config, operator_urdf(config)), (changed, operator_urdf(changed))):
        root = ET.fromstring(urdf)
        joints = {j.get("name"): j for j in root.iter("joint") if j.get("type") == "revolute"}
        assert sorted(joints) == sorted(uhex.JOINT_FULL_NAMES)
        for finger in ("Index", "Middle", "Ring", "Little"):
            f = cfg.fingers[finger]
            pip = joints[f"UHEx_{finger}_PIP_Flexion"]
            assert float(pip.find("origin").get("xyz").split()[0]) == round(f.proximal_length_m, 5)
            tip_link = next(link for link in root.iter("link") if link.get("name") == f"op_{finger}_PIP_Flexion")
            assert float(tip_link.find("visual/geometry/cylinder").get("length")) == round(f.middle_length_m, 5)
            assert joints[f"UHEx_{finger}_MCP_Flexion"].find("axis").get("xyz") == "0 0 -1"  # flexion towards -y
    assert plane_link("Index", config.fingers["Index"]) == "op_Index_MCP_Abduction"  # the plane abducts with it
    assert plane_link("Middle", config.fingers["Middle"]) == "op_Middle_base"
    assert plane_link("Thumb", config.fingers["Thumb"]) == "op_Thumb_CMC_Abduction"
