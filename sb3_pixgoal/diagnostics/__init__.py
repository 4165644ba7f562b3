"""What is measured about a run and never reaches the policy: distance and success on true states, and the actor's
saturation (the dead-seed warning)."""
