"""certify.control."""
