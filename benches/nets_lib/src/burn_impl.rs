//! The bench model in burn 0.22 (CPU: the `flex` or `ndarray` backend, wrapped by autodiff).

use crate::{time, Case};
use burn::tensor::activation::relu;
use burn::tensor::module::{conv2d, max_pool2d};
use burn::tensor::ops::{ConvOptions, MaxPoolOptions};
use burn::tensor::{Device, Distribution, Tensor};

struct Conv {
    w: Tensor<4>,
    b: Option<Tensor<1>>,
    stride: usize,
    pad: usize,
}

struct Bn {
    g: Tensor<1>,
    b: Tensor<1>,
}

fn conv(dev: &Device, cin: usize, cout: usize, k: usize, stride: usize, bias: bool) -> Conv {
    let std = (2.0 / (cin * k * k) as f64).sqrt();
    let w = Tensor::random([cout, cin, k, k], Distribution::Normal(0.0, std), dev).require_grad();
    let b = bias.then(|| Tensor::zeros([cout], dev).require_grad());
    Conv { w, b, stride, pad: k / 2 }
}

fn bn(dev: &Device, c: usize) -> Bn {
    Bn { g: Tensor::ones([c], dev).require_grad(), b: Tensor::zeros([c], dev).require_grad() }
}

impl Conv {
    fn fwd(&self, x: Tensor<4>) -> Tensor<4> {
        let opts = ConvOptions::new([self.stride; 2], [self.pad; 2], [1, 1], 1);
        conv2d(x, self.w.clone(), self.b.clone(), opts)
    }
}

impl Bn {
    /// Train-mode BatchNorm: batch statistics over (N, H, W), biased variance, eps 1e-5.
    fn fwd(&self, x: Tensor<4>) -> Tensor<4> {
        let c = self.g.dims()[0];
        let mean = x.clone().mean_dim(0).mean_dim(2).mean_dim(3);
        let xc = x - mean;
        let var = xc.clone().square().mean_dim(0).mean_dim(2).mean_dim(3);
        let y = xc / (var + 1e-5).sqrt();
        y * self.g.clone().reshape([1, c, 1, 1]) + self.b.clone().reshape([1, c, 1, 1])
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
    fn fwd(&self, x: Tensor<4>) -> Tensor<4> {
        let t = relu(self.b1.fwd(self.c1.fwd(x.clone())));
        let y = self.b2.fwd(self.c2.fwd(t));
        let idn = match &self.down {
            Some((c, b)) => b.fwd(c.fwd(x)),
            None => x,
        };
        relu(y + idn)
    }
}

/// Bilinear ×2 along `dim`, align_corners = false, as in the candle twin.
fn up2_dim(x: Tensor<4>, dim: usize) -> Tensor<4> {
    let n = x.dims()[dim];
    let xp = Tensor::cat(vec![x.clone().narrow(dim, 0, 1), x.clone(), x.clone().narrow(dim, n - 1, 1)], dim);
    let (a, b, c) = (xp.clone().narrow(dim, 0, n), xp.clone().narrow(dim, 1, n), xp.narrow(dim, 2, n));
    let even = a * 0.25 + b.clone() * 0.75;
    let odd = b * 0.75 + c * 0.25;
    let mut shape = x.dims();
    shape[dim] *= 2;
    Tensor::stack::<5>(vec![even, odd], dim + 1).reshape(shape)
}

fn up2(x: Tensor<4>) -> Tensor<4> {
    up2_dim(up2_dim(x, 2), 3)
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
    fn fwd(&self, x: Tensor<4>) -> Tensor<4> {
        let l0 = relu(self.bn1.fwd(self.conv1.fwd(x)));
        let pool = MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]);
        let mut cur = max_pool2d(l0.clone(), pool);
        let mut skips = vec![l0];
        for stage in &self.layers {
            for b in stage {
                cur = b.fwd(cur);
            }
            skips.push(cur.clone());
        }
        let mut y = relu(self.skip[4].fwd(skips[4].clone()));
        for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
            y = up2(y);
            let s = relu(self.skip[l].fwd(skips[l].clone()));
            y = relu(self.up[i].fwd(Tensor::cat(vec![y, s], 1)));
        }
        y = relu(self.orig.fwd(up2(y)));
        self.last.fwd(y)
    }
}

fn sync(t: Tensor<1>) {
    let _: f32 = t.into_scalar();
}

/// (forward s, forward + backward s).
pub fn run(case: &Case, reps: usize, dev: Device) -> (f64, f64) {
    let dev = dev.autodiff();
    let b = case.batch;
    if case.name.starts_with("sgemm") {
        let n = case.res;
        let dev = dev.inner();
        let a = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), &dev);
        let c = Tensor::<2>::random([n, n], Distribution::Normal(0.0, 1.0), &dev);
        let t = time(reps, || sync(a.clone().matmul(c.clone()).sum()));
        return (t, f64::NAN);
    }
    if case.name.starts_with("resnet") {
        let blocks = [Block::new(&dev, 64, 64, 1), Block::new(&dev, 64, 64, 1)];
        let x = Tensor::<4>::random([b, 64, case.res, case.res], Distribution::Normal(0.0, 1.0), &dev);
        let f = |x: Tensor<4>| blocks[1].fwd(blocks[0].fwd(x));
        let fwd = time(reps, || sync(f(x.clone()).sum()));
        let fb = time(reps, || {
            let _ = f(x.clone()).square().mean().backward();
        });
        return (fwd, fb);
    }
    let net = UNet::new(&dev);
    let x = Tensor::<4>::random([b, 3, case.res, case.res], Distribution::Normal(0.0, 1.0), &dev);
    let fwd = time(reps, || sync(net.fwd(x.clone()).sum()));
    let fb = time(reps, || {
        let _ = net.fwd(x.clone()).square().mean().backward();
    });
    (fwd, fb)
}
