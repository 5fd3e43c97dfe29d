"""Plain nn.Modules and losses (tokenizer, WALT alignment, JEPA-Traj + SIGReg, planner, flow); no Lightning here."""
