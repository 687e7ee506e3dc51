"""The MuJoCo side: MJCF scene build, batched physics, compiled-model cache, rendering, export."""
