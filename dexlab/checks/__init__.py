"""Contract checkers for a new trial kind or job kind (`dexlab check executor|learner KIND`),
the same checks tests/test_executor_contract.py and tests/test_learner_contract.py run."""
