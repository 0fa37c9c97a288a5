"""certify.conditions."""
