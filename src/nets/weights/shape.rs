//! The widths of a member's networks ([`NetShape`]): SurfEmb's U-Net with every encoder and decoder channel count
//! scaled by a width multiplier w ∈ {1, ½, ¼, ⅛} (w = 1 is SurfEmb: 64/128/256/512), and the SIREN's hidden width
//! (SurfEmb: 256). The 3-channel input, the 13-channel heads and the 12-D keys never change. Members store no
//! shape of their own: it is read back from the tensors ([`super::MemberWeights::net_shape`]) and every tensor is
//! checked against the shape it implies ([`super::MemberWeights::check_shape`]).

use super::{Conv, Linear, MemberWeights, SirenWeights, EMB_DIM, HEAD_CHANNELS};
use crate::{Error, Result};

/// SurfEmb's encoder stem width (w = 1).
pub const SURFEMB_BASE_CH: usize = 64;
/// SurfEmb's SIREN hidden width.
pub const SURFEMB_SIREN_HIDDEN: usize = 256;
/// The allowed width divisors 1/w: w ∈ {1, ½, ¼, ⅛}, so the narrowest stem has 8 channels.
pub const WIDTH_DIVISORS: [usize; 4] = [1, 2, 4, 8];
/// The widest SIREN hidden layer accepted: 16× SurfEmb's (a typo in a hand-built shape, not a file, would
/// otherwise ask for gigabytes).
pub const MAX_SIREN_HIDDEN: usize = 4096;

/// A member's widths: the encoder stem's channels `base_ch` = 64·w and the SIREN hidden width. Every other channel
/// count is a fixed multiple of `base_ch` (the methods below), as in SurfEmb.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub struct NetShape {
    /// Output channels of conv1 and layer1: 64·w (64 at w = 1).
    pub base_ch: usize,
    /// Width of the SIREN's three sine layers (256 in SurfEmb).
    pub siren_hidden: usize,
}

impl Default for NetShape {
    fn default() -> Self {
        Self::SURFEMB
    }
}

impl NetShape {
    /// SurfEmb's networks: w = 1, SIREN hidden 256.
    pub const SURFEMB: NetShape = NetShape { base_ch: SURFEMB_BASE_CH, siren_hidden: SURFEMB_SIREN_HIDDEN };

    /// A checked shape: `base_ch` = 64/d for d in [`WIDTH_DIVISORS`], `siren_hidden` in 1..=[`MAX_SIREN_HIDDEN`].
    pub fn new(base_ch: usize, siren_hidden: usize) -> Result<Self> {
        if !WIDTH_DIVISORS.iter().any(|&d| SURFEMB_BASE_CH / d == base_ch) {
            return Err(Error::invalid(
                "network width",
                format!("{base_ch} stem channels: must be 64·w for w in {{1, 1/2, 1/4, 1/8}} (64, 32, 16 or 8)"),
            ));
        }
        if !(1..=MAX_SIREN_HIDDEN).contains(&siren_hidden) {
            return Err(Error::invalid(
                "SIREN hidden width",
                format!("{siren_hidden}: must be 1 to {MAX_SIREN_HIDDEN} (SurfEmb: 256)"),
            ));
        }
        Ok(NetShape { base_ch, siren_hidden })
    }

    /// The shape of width multiplier `w` (exactly 1, 0.5, 0.25 or 0.125) and SIREN hidden width `siren_hidden`.
    pub fn from_width(w: f64, siren_hidden: usize) -> Result<Self> {
        match WIDTH_DIVISORS.iter().find(|&&d| w == 1.0 / d as f64) {
            Some(&d) => Self::new(SURFEMB_BASE_CH / d, siren_hidden),
            None => Err(Error::invalid("width multiplier", format!("{w}: must be 1, 0.5, 0.25 or 0.125"))),
        }
    }

    /// The width multiplier w = base_ch / 64.
    pub fn width_multiplier(&self) -> f64 {
        self.base_ch as f64 / SURFEMB_BASE_CH as f64
    }

    /// w as text: "1", "1/2", "1/4" or "1/8" (for errors and metadata).
    pub fn width_label(&self) -> String {
        match SURFEMB_BASE_CH / self.base_ch.max(1) {
            1 => "1".to_string(),
            d => format!("1/{d}"),
        }
    }

    /// Output channels of ResNet18's layer1..layer4: 64w, 128w, 256w, 512w.
    pub fn layer_ch(&self) -> [usize; 4] {
        let b = self.base_ch;
        [b, 2 * b, 4 * b, 8 * b]
    }

    /// Channels (in = out) of the five skip projections layer0_1x1..layer4_1x1: 64w, 64w, 128w, 256w, 512w.
    pub fn skip_ch(&self) -> [usize; 5] {
        let b = self.base_ch;
        [b, b, 2 * b, 4 * b, 8 * b]
    }

    /// (cin, cout) of conv_up3, conv_up2, conv_up1, conv_up0: (768w, 512w), (640w, 256w), (320w, 256w),
    /// (320w, 128w); each cin is the upsampled map's channels plus its skip's.
    pub fn up_ch(&self) -> [(usize, usize); 4] {
        let b = self.base_ch;
        [(12 * b, 8 * b), (10 * b, 4 * b), (5 * b, 4 * b), (5 * b, 2 * b)]
    }

    /// (cin, cout) of conv_original_size: (128w, 64w).
    pub fn original_size_ch(&self) -> (usize, usize) {
        (2 * self.base_ch, self.base_ch)
    }

    /// Input channels of a head's conv_last (64w → 13).
    pub fn head_cin(&self) -> usize {
        self.base_ch
    }

    /// (out, in) of the SIREN's net.0 .. net.3: (h, 3), (h, h), (h, h), (12, h).
    pub fn siren_dims(&self) -> [(usize, usize); 4] {
        let h = self.siren_hidden;
        [(h, 3), (h, h), (h, h), (EMB_DIM, h)]
    }
}

/// Checks one convolution's geometry and buffer lengths against what the shape implies.
fn check_conv(c: &Conv, name: &str, cout: usize, cin: usize, k: usize, stride: usize) -> Result<()> {
    let got = [c.cout, c.cin, c.k, c.stride, c.pad];
    let want = [cout, cin, k, stride, k / 2];
    if got != want {
        return Err(Error::shape(format!("{name} [cout, cin, k, stride, pad]"), &want, &got));
    }
    if c.w.len() != cout * cin * k * k || c.b.len() != cout {
        return Err(Error::shape(
            format!("{name} weights and bias"),
            &[cout * cin * k * k, cout],
            &[c.w.len(), c.b.len()],
        ));
    }
    Ok(())
}

fn check_linear(l: &Linear, name: &str, out_f: usize, in_f: usize) -> Result<()> {
    if (l.out_f, l.in_f) != (out_f, in_f) || l.w.len() != out_f * in_f || l.b.len() != out_f {
        return Err(Error::shape(
            format!("{name} [out, in, weights, bias]"),
            &[out_f, in_f, out_f * in_f, out_f],
            &[l.out_f, l.in_f, l.w.len(), l.b.len()],
        ));
    }
    Ok(())
}

impl SirenWeights {
    /// The hidden width (net.0's outputs).
    pub fn hidden(&self) -> usize {
        self.layers[0].out_f
    }

    /// Checks every layer against a SIREN 3→h→h→h→12 with h = [`Self::hidden`]; `name` prefixes errors.
    pub fn check(&self, name: &str) -> Result<()> {
        let shape = NetShape { base_ch: SURFEMB_BASE_CH, siren_hidden: self.hidden() };
        for (i, (l, (o, n))) in self.layers.iter().zip(shape.siren_dims()).enumerate() {
            check_linear(l, &format!("{name}.net.{i}"), o, n)?;
        }
        Ok(())
    }
}

impl MemberWeights {
    /// The member's widths as its tensors give them: the stem's output channels and the first SIREN's hidden
    /// width (unchecked; [`Self::check_shape`] checks every tensor against them).
    pub fn net_shape(&self) -> NetShape {
        NetShape {
            base_ch: self.encoder.conv1.conv.cout,
            siren_hidden: self.sirens.first().map_or(SURFEMB_SIREN_HIDDEN, |s| s.hidden()),
        }
    }

    /// The width multiplier w (1 for SurfEmb's networks).
    pub fn width_multiplier(&self) -> f64 {
        self.net_shape().width_multiplier()
    }

    /// The stem's channels, 64·w.
    pub fn base_channels(&self) -> usize {
        self.encoder.conv1.conv.cout
    }

    /// The SIREN hidden width (SurfEmb: 256).
    pub fn siren_hidden(&self) -> usize {
        self.net_shape().siren_hidden
    }

    /// Checks that the widths are allowed ([`NetShape::new`]) and that every convolution, BatchNorm, head and
    /// SIREN layer has the geometry they imply (one decoder per head index in range, all SIRENs of one hidden
    /// width); returns the shape. Members built in memory (training, tests) are checked here before upload.
    pub fn check_shape(&self) -> Result<NetShape> {
        let s = self.net_shape();
        NetShape::new(s.base_ch, s.siren_hidden)
            .map_err(|e| Error::invalid("member", format!("{e} (from encoder.conv1 and sirens[0].net.0)")))?;
        let e = &self.encoder;
        check_conv(&e.conv1.conv, "encoder.conv1", s.base_ch, 3, 7, 2)?;
        let mut cbn = vec![(&e.conv1, "encoder.conv1".to_string())];
        let mut cin = s.base_ch;
        for (l, (stage, c)) in e.layers.iter().zip(s.layer_ch()).enumerate() {
            for (b, blk) in stage.iter().enumerate() {
                let n = format!("encoder.layer{}.{b}", l + 1);
                let (first, stride) = if b == 0 { (cin, if l > 0 { 2 } else { 1 }) } else { (c, 1) };
                check_conv(&blk.conv1.conv, &format!("{n}.conv1"), c, first, 3, stride)?;
                check_conv(&blk.conv2.conv, &format!("{n}.conv2"), c, c, 3, 1)?;
                match (&blk.downsample, l > 0 && b == 0) {
                    (Some(d), true) => {
                        check_conv(&d.conv, &format!("{n}.downsample"), c, cin, 1, 2)?;
                        cbn.push((d, format!("{n}.downsample")));
                    }
                    (None, false) => {}
                    (d, want) => {
                        return Err(Error::invalid(
                            format!("member {n}"),
                            format!("downsample {} but {} expected", d.is_some(), want),
                        ))
                    }
                }
                cbn.push((&blk.conv1, format!("{n}.conv1")));
                cbn.push((&blk.conv2, format!("{n}.conv2")));
            }
            cin = c;
        }
        for (c, n) in cbn {
            let bn = &c.bn;
            let lens = [bn.gamma.len(), bn.beta.len(), bn.mean.len(), bn.var.len()];
            if lens != [c.conv.cout; 4] {
                return Err(Error::shape(format!("{n} BatchNorm [γ, β, μ, σ²] lengths"), &[c.conv.cout; 4], &lens));
            }
        }
        for (i, d) in self.decoders.iter().enumerate() {
            let n = |x: &str| format!("decoder{i}.{x}");
            for (l, (c, ch)) in d.skip.iter().zip(s.skip_ch()).enumerate() {
                check_conv(c, &n(&format!("layer{l}_1x1")), ch, ch, 1, 1)?;
            }
            for (l, (c, (ci, co))) in d.up.iter().zip(s.up_ch()).enumerate() {
                check_conv(c, &n(&format!("up{l}")), co, ci, 3, 1)?;
            }
            let (ci, co) = s.original_size_ch();
            check_conv(&d.original_size, &n("conv_original_size"), co, ci, 3, 1)?;
        }
        for (i, h) in self.heads.iter().enumerate() {
            if h.decoder >= self.decoders.len() {
                return Err(Error::invalid(
                    format!("member head {i}"),
                    format!("decoder {} ≥ {} decoders", h.decoder, self.decoders.len()),
                ));
            }
            check_conv(&h.conv_last, &format!("head{i}.conv_last"), HEAD_CHANNELS, s.head_cin(), 1, 1)?;
        }
        if self.sirens.len() != self.heads.len() {
            return Err(Error::invalid(
                "member",
                format!("{} heads but {} SIRENs: one of each per object", self.heads.len(), self.sirens.len()),
            ));
        }
        for (i, si) in self.sirens.iter().enumerate() {
            if si.hidden() != s.siren_hidden {
                return Err(Error::invalid(
                    format!("member SIREN {i}"),
                    format!("hidden width {} but SIREN 0 has {}: one width per member", si.hidden(), s.siren_hidden),
                ));
            }
            si.check(&format!("mlps.{i}"))?;
        }
        Ok(s)
    }
}
