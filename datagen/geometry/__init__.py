"""Pure array functions (smplx-lbs style): transforms, skinning, sampling, correspondence, FPS,
cylinders, normalization. Nothing here touches disk or imports an execution engine."""
