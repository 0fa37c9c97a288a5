"""certify.model."""
