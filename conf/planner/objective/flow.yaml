# @package planner
# The rectified-flow loss alone (raw, ae, jepa, walt, blind).
objective: flow
task: walt.tasks.LatentPlanner
