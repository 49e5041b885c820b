"""The network: GwcNet-g / GwcNet-gc (``network``), the fast path's fused layers (``layers``)
and Triton kernels (``kernels``), CUDA-graph replay (``graphs``), the cost-volume op bindings
(``ops``: gwc_ops or the reference modules), checkpoints (``checkpoint``) and the shipped
weights (``pretrained``)."""
