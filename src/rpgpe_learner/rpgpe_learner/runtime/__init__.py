"""The in-process runtime: the batched MuJoCo backends, the trial workers, the
ask -> trials -> tell loop with its bag writer, and resume from the episode bags."""
