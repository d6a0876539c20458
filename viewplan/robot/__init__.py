"""The robot in the loop (issue 11): arm models, kinematics, the cell's collision checks,
reach, joint-space ordering, collision-free legs and controller exports.

Pure library code (numpy, scipy, Open3D): no Prefect, Zarr or Rerun.  Entry points:

* :func:`viewplan.robot.config.build_cell` - a frozen :class:`~viewplan.robot.collision.Cell`
  from a :class:`~viewplan.robot.config.RobotConfig` and the part mesh (part frame, mm);
* :func:`viewplan.robot.reach.compute_reach` - every IK configuration of every candidate
  with a reason code (4 unreachable, 5 joint_limits, 6 singular, 7 arm_collides,
  8 tool_collides; 0 valid);
* :func:`viewplan.robot.pipeline.plan_robot_tour` - tours (a)/(b)/(c), legs, program;
* :mod:`viewplan.robot.program` - robot_program.json (schema), URScript, CSV.
"""

__all__ = ["models", "kinematics", "config", "collision", "reach", "motion", "timing", "ordering", "pipeline",
           "program", "help"]
