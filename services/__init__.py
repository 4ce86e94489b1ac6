"""Long-running services besides the orchestrator: the primitive store, the recorder, the router."""
