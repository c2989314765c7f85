"""The bottom layer: the learning rule (`rule`), the policy maps (`maps`), the counter-based
random numbers (`prng`) and the step-size schedules (`schedules`). Pure JAX on arrays; it
imports nothing else of pimax."""
