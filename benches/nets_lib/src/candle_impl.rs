//! The bench model in candle (candle-core 0.11, CPU).

use crate::{time, Case};
use candle_core::{DType, Device, Result, Tensor, Var};

struct Conv {
    w: Var,
    b: Option<Var>,
    stride: usize,
    pad: usize,
}

struct Bn {
    g: Var,
    b: Var,
}

fn conv(dev: &Device, cin: usize, cout: usize, k: usize, stride: usize, bias: bool) -> Conv {
    let std = (2.0 / (cin * k * k) as f64).sqrt();
    let w = Var::randn(0f32, std as f32, (cout, cin, k, k), dev).unwrap();
    let b = bias.then(|| Var::zeros(cout, DType::F32, dev).unwrap());
    Conv { w, b, stride, pad: k / 2 }
}

fn bn(dev: &Device, c: usize) -> Bn {
    Bn { g: Var::ones(c, DType::F32, dev).unwrap(), b: Var::zeros(c, DType::F32, dev).unwrap() }
}

impl Conv {
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let y = x.conv2d(&self.w, self.pad, self.stride, 1, 1)?;
        match &self.b {
            Some(b) => y.broadcast_add(&b.reshape((1, (), 1, 1))?),
            None => Ok(y),
        }
    }
}

impl Bn {
    /// Train-mode BatchNorm: batch statistics over (N, H, W), biased variance, eps 1e-5.
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(0)?.mean_keepdim(2)?.mean_keepdim(3)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(0)?.mean_keepdim(2)?.mean_keepdim(3)?;
        let y = xc.broadcast_div(&(var + 1e-5)?.sqrt()?)?;
        y.broadcast_mul(&self.g.reshape((1, (), 1, 1))?)?.broadcast_add(&self.b.reshape((1, (), 1, 1))?)
    }
}

struct Block {
    c1: Conv,
    b1: Bn,
    c2: Conv,
    b2: Bn,
    down: Option<(Conv, Bn)>,
}

impl Block {
    fn new(dev: &Device, cin: usize, cout: usize, stride: usize) -> Self {
        let down = (stride != 1 || cin != cout).then(|| (conv(dev, cin, cout, 1, stride, false), bn(dev, cout)));
        Block {
            c1: conv(dev, cin, cout, 3, stride, false),
            b1: bn(dev, cout),
            c2: conv(dev, cout, cout, 3, 1, false),
            b2: bn(dev, cout),
            down,
        }
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let t = self.b1.fwd(&self.c1.fwd(x)?)?.relu()?;
        let y = self.b2.fwd(&self.c2.fwd(&t)?)?;
        let idn = match &self.down {
            Some((c, b)) => b.fwd(&c.fwd(x)?)?,
            None => x.clone(),
        };
        (y + idn)?.relu()
    }
}

/// Bilinear ×2 along `dim`, align_corners = false: out[2i] = ¼x[i−1] + ¾x[i], out[2i+1] = ¾x[i] + ¼x[i+1], edges
/// replicated (PyTorch's clamping).
fn up2_dim(x: &Tensor, dim: usize) -> Result<Tensor> {
    let n = x.dim(dim)?;
    let xp = Tensor::cat(&[x.narrow(dim, 0, 1)?, x.clone(), x.narrow(dim, n - 1, 1)?], dim)?;
    let (a, b, c) = (xp.narrow(dim, 0, n)?, xp.narrow(dim, 1, n)?, xp.narrow(dim, 2, n)?);
    let even = ((a * 0.25)? + (&b * 0.75)?)?;
    let odd = ((b * 0.75)? + (c * 0.25)?)?;
    let mut shape = x.dims().to_vec();
    shape[dim] *= 2;
    Tensor::stack(&[even, odd], dim + 1)?.reshape(shape)
}

fn up2(x: &Tensor) -> Result<Tensor> {
    up2_dim(&up2_dim(x, 2)?, 3)
}

/// Max-pool 3×3, stride 2, pad 1, as the maximum of the nine stride-2 shifted views: candle 0.11 has no backward
/// for `max_pool2d` with kernel ≠ stride. The input is ≥ 0 after ReLU, so zero padding equals −∞ padding.
fn maxpool3s2(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4()?;
    let (ho, wo) = (h / 2, w / 2);
    let xp = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?;
    let mut m: Option<Tensor> = None;
    for dy in 0..3 {
        for dx in 0..3 {
            let v = xp.narrow(2, dy, 2 * ho)?.narrow(3, dx, 2 * wo)?.contiguous()?;
            let v = v.reshape((b, c, ho, 2, wo, 2))?.narrow(3, 0, 1)?.narrow(5, 0, 1)?.reshape((b, c, ho, wo))?;
            m = Some(match m {
                None => v,
                Some(m) => m.maximum(&v)?,
            });
        }
    }
    Ok(m.unwrap())
}

struct UNet {
    conv1: Conv,
    bn1: Bn,
    layers: Vec<Vec<Block>>,
    skip: Vec<Conv>,
    up: Vec<Conv>,
    orig: Conv,
    last: Conv,
}

impl UNet {
    fn new(dev: &Device) -> Self {
        let ch = [64, 128, 256, 512];
        let layers = (0..4)
            .map(|l| {
                let cin = if l == 0 { 64 } else { ch[l - 1] };
                vec![Block::new(dev, cin, ch[l], if l == 0 { 1 } else { 2 }), Block::new(dev, ch[l], ch[l], 1)]
            })
            .collect();
        UNet {
            conv1: conv(dev, 3, 64, 7, 2, false),
            bn1: bn(dev, 64),
            layers,
            skip: [64, 64, 128, 256, 512].iter().map(|&c| conv(dev, c, c, 1, 1, true)).collect(),
            up: [(768, 512), (640, 256), (320, 256), (320, 128)].iter().map(|&(i, o)| conv(dev, i, o, 3, 1, true)).collect(),
            orig: conv(dev, 128, 64, 3, 1, true),
            last: conv(dev, 64, 13, 1, 1, true),
        }
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let l0 = self.bn1.fwd(&self.conv1.fwd(x)?)?.relu()?;
        let mut cur = maxpool3s2(&l0)?;
        let mut skips = vec![l0];
        for stage in &self.layers {
            for b in stage {
                cur = b.fwd(&cur)?;
            }
            skips.push(cur.clone());
        }
        let mut y = self.skip[4].fwd(&skips[4])?.relu()?;
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            y = up2(&y)?;
            let s = self.skip[l].fwd(&skips[l])?.relu()?;
            y = self.up[i].fwd(&Tensor::cat(&[y, s], 1)?)?.relu()?;
        }
        y = self.orig.fwd(&up2(&y)?)?.relu()?;
        self.last.fwd(&y)
    }
}

/// (forward s, forward + backward s).
pub fn run(case: &Case, reps: usize) -> (f64, f64) {
    let dev = Device::Cpu;
    let b = case.batch;
    if case.name.starts_with("sgemm") {
        let n = case.res;
        let a = Tensor::randn(0f32, 1.0, (n, n), &dev).unwrap();
        let c = Tensor::randn(0f32, 1.0, (n, n), &dev).unwrap();
        let t = time(reps, || {
            a.matmul(&c).unwrap();
        });
        return (t, f64::NAN);
    }
    if case.name.starts_with("resnet") {
        let blocks = [Block::new(&dev, 64, 64, 1), Block::new(&dev, 64, 64, 1)];
        let x = Tensor::randn(0f32, 1.0, (b, 64, case.res, case.res), &dev).unwrap();
        let f = |x: &Tensor| blocks[1].fwd(&blocks[0].fwd(x).unwrap()).unwrap();
        let fwd = time(reps, || {
            f(&x);
        });
        let fb = time(reps, || {
            f(&x).sqr().unwrap().mean_all().unwrap().backward().unwrap();
        });
        return (fwd, fb);
    }
    let net = UNet::new(&dev);
    let x = Tensor::randn(0f32, 1.0, (b, 3, case.res, case.res), &dev).unwrap();
    let fwd = time(reps, || {
        net.fwd(&x).unwrap();
    });
    let fb = time(reps, || {
        net.fwd(&x).unwrap().sqr().unwrap().mean_all().unwrap().backward().unwrap();
    });
    (fwd, fb)
}
