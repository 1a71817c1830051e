"""The continual protocol: task stream and data guard, replay memory, driver, evaluator."""
