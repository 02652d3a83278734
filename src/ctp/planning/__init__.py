"""Planning: inverse dynamics, the critic and the receding-horizon planner (paper Algorithm 2)."""
