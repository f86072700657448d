"""scmil controller: MPC (CasADi), LoHA, fuzzy arbitration, C code generation, Python reference."""
