"""ordertrack service layer: CLI, REST API, job store, worker pool, client."""
