"""MuJoCo pick-and-place evaluation: the paper's four tasks, a 6-DoF arm with a parallel gripper, scripted expert
demonstrations, the policy interface, rollouts and reports."""
