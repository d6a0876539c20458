"""Rerun layouts of viewplan recordings: pure functions returning ``rerun.blueprint`` objects.

`paths` names every entity and timeline (the hierarchy's one definition);
`plan` lays them out and writes ``plan.rbl``.
"""

from rerun_blueprints.paths import METHODS, Paths, Timelines
from rerun_blueprints.plan import APP_ID, DEFAULT_RBL, plan_blueprint, save_plan_blueprint

__all__ = ["METHODS", "Paths", "Timelines", "APP_ID", "DEFAULT_RBL", "plan_blueprint", "save_plan_blueprint"]
