# repa's settings at scale=paper (only what differs from planner/objective/repa.yaml)
repa:
  hidden: 2048              # (REPA)
