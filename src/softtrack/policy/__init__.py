"""The learner over the frozen teacher: the bounded residual actor, the critic and the checkpoint room."""
