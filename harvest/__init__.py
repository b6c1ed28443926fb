"""teasim.harvest: IK, the closed-loop harvest episode and the command-line tool."""

import sim  # noqa: F401  (sets MUJOCO_GL=egl before any harvest module loads mujoco)
