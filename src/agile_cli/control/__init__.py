"""Controllers: what maps observations to motor targets (the policy, the composite of Fig. 5E)."""
