"""The paper's protocol and its baselines: one module per kind of arm, the arm table, and `run`."""
