"""scmil controller: MPC formulation, LoHA, fuzzy arbitration, C code generation, Python reference."""
