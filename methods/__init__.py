"""The methods' pure arithmetic (ES tables and optimisers, DMPs, novelty, shape identity): it
imports only `schemas` and numerical libraries, so every service and worker may import it."""
