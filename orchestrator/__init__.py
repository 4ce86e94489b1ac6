"""The job queue, the lease scheduler, and the pure ask/tell learners."""
