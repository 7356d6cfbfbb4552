"""Pure, compiled functions of the bench physics (thesis ch. 5)."""
