"""The solver's refusal: bad or degenerate input, with a reason an operator can act on."""


class SolveInputError(ValueError):
    """Input the solver refuses (too few pairs, degenerate geometry, NaN, bad shapes)."""
