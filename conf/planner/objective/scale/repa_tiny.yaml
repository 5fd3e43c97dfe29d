# repa's settings at scale=tiny (only what differs from planner/objective/repa.yaml)
repa:
  hidden: 32
