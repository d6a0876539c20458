"""``python -m rerun_blueprints [PATH]``: write the default layout as ``rerun_blueprints/plan.rbl``."""

import sys

from rerun_blueprints.plan import DEFAULT_RBL, save_plan_blueprint

print(save_plan_blueprint(*(sys.argv[1:2] or [DEFAULT_RBL])))
