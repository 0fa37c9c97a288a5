"""certify.report."""
