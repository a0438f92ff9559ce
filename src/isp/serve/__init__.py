"""Real-robot deployment: policy server, client, camera pipeline and action-chunk executor."""
