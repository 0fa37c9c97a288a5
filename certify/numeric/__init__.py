"""certify.numeric."""
