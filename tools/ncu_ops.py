"""One launch of each op's kernels at the Scene Flow shape (fp32; gwc_volume also bf16), for
Nsight Compute: `ncu ... python tools/ncu_ops.py`."""
import torch

import gwc_ops

for dtype in (torch.float32, torch.bfloat16):
    left, right = (torch.randn(1, 320, 128, 240, device="cuda", dtype=dtype, requires_grad=True) for _ in range(2))
    out = gwc_ops.gwc_volume(left, right, 48, 40)
    if dtype == torch.float32:
        out.backward(torch.randn_like(out))
left, right = (torch.randn(1, 12, 128, 240, device="cuda", requires_grad=True) for _ in range(2))
out = gwc_ops.concat_volume(left, right, 48)
out.backward(torch.randn_like(out))
cost = torch.randn(1, 192, 512, 960, device="cuda", requires_grad=True)
disp = gwc_ops.soft_argmin(cost)
disp.backward(torch.randn_like(disp))
torch.cuda.synchronize()
