//! Reports: PNG plots of the calibration results ([`plots`]), the shipped font they (and later the egui debug
//! view) draw text with ([`font`]), and the guard that keeps NaN/±∞ out of written JSON ([`finite`]).

pub mod finite;
pub mod font;
pub mod loss_plot;
pub mod plots;
