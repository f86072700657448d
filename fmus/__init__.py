"""scmil fmus: the shared FMI layer, modelDescription generation and the build command."""
