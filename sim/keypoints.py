"""The keypoint schema lives in perception.keypoints (the bottom layer); re-exported for the simulator's code."""

from perception.keypoints import (  # noqa: F401
                                  FLIP_IDX,
                                  KEYPOINT_NAMES,
                                  NUM_KEYPOINTS,
                                  PICK_INDEX,
                                  SKELETON,
                                  VIS_OUTSIDE_OR_OCCLUDED,
                                  VIS_PARTLY_OCCLUDED,
                                  VIS_VISIBLE,
)
