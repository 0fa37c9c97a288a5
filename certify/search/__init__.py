"""certify.search."""
