"""certify.prove."""
