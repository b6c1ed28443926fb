"""The eight shoot keypoints, their skeleton and their horizontal-flip permutation (the shared schema: the
simulator labels with it, perception and harvest read it)."""

KEYPOINT_NAMES: tuple[str, ...] = (
    "bud_tip",
    "leaf1_tip",
    "leaf1_node",
    "leaf2_tip",
    "leaf2_node",
    "leaf3_tip",
    "leaf3_node",
    "pick_point",
)
NUM_KEYPOINTS = len(KEYPOINT_NAMES)
PICK_INDEX = KEYPOINT_NAMES.index("pick_point")
LEAF3_NODE = KEYPOINT_NAMES.index("leaf3_node")  # the stem node above the pick point

# Stem from bud to pick point, plus each leaf's tip to its node (0-based indices).
SKELETON: tuple[tuple[int, int], ...] = (
    (0, 2), (2, 4), (4, 6), (6, 7),  # stem: bud_tip - leaf1_node - leaf2_node - leaf3_node - pick_point
    (1, 2), (3, 4), (5, 6),  # leaves: tip - node
)

# No keypoint has a left/right twin: a mirrored shoot keeps every name.
FLIP_IDX: tuple[int, ...] = tuple(range(NUM_KEYPOINTS))

# COCO visibility flags.
VIS_OUTSIDE_OR_OCCLUDED = 0
VIS_PARTLY_OCCLUDED = 1
VIS_VISIBLE = 2
