"""The robot in the loop: arm models, kinematics, the cell's collision checks,
reach, joint-space ordering, collision-free legs and controller exports.

Pure library code (numpy, scipy, Open3D; matplotlib for the sheet): no Prefect, Zarr or Rerun.  Entry points:

* :func:`viewplan.robot.config.build_cell` - a frozen :class:`~viewplan.robot.collision.Cell`
  from a :class:`~viewplan.robot.config.RobotConfig` and the part mesh (part frame, mm);
* :func:`viewplan.robot.reach.compute_reach` - every IK configuration of every candidate
  with a reason code (4 unreachable, 5 joint_limits, 6 singular, 7 arm_collides,
  8 tool_collides; 0 valid);
* :func:`viewplan.robot.pipeline.plan_robot_tour` - the tours (``cartesian_nearest``, ``cartesian_dp``, ``joint_space``), legs, program;
* :mod:`viewplan.robot.program` - robot_program.json (schema 2.0: the part's pose and setup,
  the halt before a leg that could not be planned), URScript, CSV;
* :func:`viewplan.robot.sheet.render_setup_sheet` - the setup sheet PNG an operator places
  the part by (top and side view of the table, the arm's base, the covered faces);
* :mod:`viewplan.robot.setups` - the part's resting poses, one selection across setups, the
  placement search.
"""

__all__ = ["models", "kinematics", "config", "collision", "reach", "motion", "timing", "ordering", "pipeline",
           "program", "sheet", "help", "setups"]
