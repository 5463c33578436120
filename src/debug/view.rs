//! Headless egui: lays out a [`DebugView`] in one panel and renders it with egui-wgpu into an offscreen
//! texture on the engine's device, then reads the pixels back. Two passes are run because egui spends the first
//! one measuring; animations are off, so the same view gives the same pixels.

use super::{DebugImage, DebugView};
use crate::gpu::GpuContext;
use crate::{Error, Result};
use egui::{Color32, FontData, FontDefinitions, FontFamily, Pos2, Rect, Stroke, Vec2};
use std::sync::Arc;

fn fonts() -> FontDefinitions {
    let mut defs = FontDefinitions::empty();
    defs.font_data.insert("dejavu".into(), Arc::new(FontData::from_static(crate::report::font::DEJAVU_SANS_TTF)));
    for fam in [FontFamily::Proportional, FontFamily::Monospace] {
        defs.families.insert(fam, vec!["dejavu".into()]);
    }
    defs
}

fn color(c: [u8; 3]) -> Color32 {
    Color32::from_rgb(c[0], c[1], c[2])
}

fn draw_reliability(ui: &mut egui::Ui, view: &DebugView, side: f32) {
    let legend_h = 16.0 * view.reliability.len() as f32 + 8.0;
    let (resp, painter) = ui.allocate_painter(Vec2::new(side + 60.0, side + 44.0 + legend_h), egui::Sense::hover());
    let origin = resp.rect.min + Vec2::new(44.0, 8.0);
    let plot = Rect::from_min_size(origin, Vec2::splat(side));
    let to_px = |p: f64, q: f64| Pos2::new(plot.left() + p as f32 * side, plot.bottom() - q as f32 * side);
    painter.rect_filled(plot, 0.0, Color32::from_gray(250));
    let grid = Stroke::new(1.0, Color32::from_gray(215));
    let text = Color32::from_gray(30);
    for i in 0..=10 {
        let v = i as f64 / 10.0;
        painter.line_segment([to_px(v, 0.0), to_px(v, 1.0)], grid);
        painter.line_segment([to_px(0.0, v), to_px(1.0, v)], grid);
        if i % 2 == 0 {
            let font = egui::FontId::proportional(11.0);
            painter.text(
                to_px(v, 0.0) + Vec2::new(0.0, 4.0),
                egui::Align2::CENTER_TOP,
                format!("{v:.1}"),
                font.clone(),
                text,
            );
            painter.text(
                to_px(0.0, v) - Vec2::new(5.0, 0.0),
                egui::Align2::RIGHT_CENTER,
                format!("{v:.1}"),
                font,
                text,
            );
        }
    }
    painter.rect_stroke(plot, 0.0, Stroke::new(1.0, Color32::from_gray(120)), egui::StrokeKind::Inside);
    painter.line_segment([to_px(0.0, 0.0), to_px(1.0, 1.0)], Stroke::new(1.5, Color32::from_gray(90)));
    for c in &view.reliability {
        let pts: Vec<Pos2> = c.points.iter().map(|&(p, q)| to_px(p.clamp(0.0, 1.0), q.clamp(0.0, 1.0))).collect();
        painter.add(egui::Shape::line(pts, Stroke::new(2.0, color(c.rgb))));
    }
    let font = egui::FontId::proportional(12.0);
    painter.text(
        Pos2::new(plot.center().x, plot.bottom() + 18.0),
        egui::Align2::CENTER_TOP,
        "expected confidence level p",
        font.clone(),
        text,
    );
    painter.text(
        plot.left_top() + Vec2::new(6.0, 4.0),
        egui::Align2::LEFT_TOP,
        "observed p̂ (diagonal = calibrated)",
        font.clone(),
        text,
    );
    for (i, c) in view.reliability.iter().enumerate() {
        // Below the axis label, so the legend never hides a curve.
        let y = plot.bottom() + 44.0 + 16.0 * i as f32;
        let x = plot.left();
        painter.line_segment([Pos2::new(x, y), Pos2::new(x + 18.0, y)], Stroke::new(3.0, color(c.rgb)));
        painter.text(Pos2::new(x + 24.0, y), egui::Align2::LEFT_CENTER, &c.label, font.clone(), text);
    }
}

fn ui(root: &mut egui::Ui, view: &DebugView, textures: &[(String, egui::TextureHandle, [f32; 2])]) {
    let frame = egui::Frame::NONE.fill(Color32::from_gray(240)).inner_margin(12.0);
    egui::CentralPanel::default().frame(frame).show(root, |ui| {
        ui.visuals_mut().override_text_color = Some(Color32::from_gray(20));
        ui.heading(&view.title);
        ui.label(egui::RichText::new(&view.subtitle).color(Color32::from_rgb(150, 40, 20)).strong());
        for n in &view.notes {
            ui.label(egui::RichText::new(n).monospace().size(12.0));
        }
        ui.add_space(6.0);
        ui.horizontal_wrapped(|ui| {
            for (caption, tex, size) in textures {
                ui.vertical(|ui| {
                    ui.label(egui::RichText::new(caption).size(12.0).strong());
                    ui.add(egui::Image::from_texture(egui::load::SizedTexture::new(tex.id(), *size)));
                });
                ui.add_space(6.0);
            }
        });
        ui.add_space(8.0);
        ui.horizontal_top(|ui| {
            ui.vertical(|ui| {
                ui.label(egui::RichText::new("ensemble standard deviation per component").strong());
                egui::Grid::new("std").striped(true).spacing([14.0, 3.0]).show(ui, |ui| {
                    for (rep, comps) in &view.std_table {
                        ui.label(egui::RichText::new(rep).strong());
                        for (name, v) in comps {
                            ui.label(egui::RichText::new(format!("{name} {v:.4}")).monospace().size(12.0));
                        }
                        ui.end_row();
                    }
                });
            });
            ui.add_space(16.0);
            if !view.reliability.is_empty() {
                ui.vertical(|ui| {
                    ui.label(egui::RichText::new("reliability diagram").strong());
                    draw_reliability(ui, view, 260.0);
                });
            }
        });
    });
}

/// Renders `view` at `width × height` px and returns RGBA8 pixels, row-major.
pub fn render_view(gpu: &GpuContext, view: &DebugView, width: u32, height: u32) -> Result<DebugImage> {
    if width == 0 || height == 0 || width > 8192 || height > 8192 {
        return Err(Error::invalid("debug view size", format!("{width}×{height}")));
    }
    let ctx = egui::Context::default();
    ctx.set_fonts(fonts());
    ctx.set_theme(egui::Theme::Light);
    ctx.all_styles_mut(|s| s.animation_time = 0.0);
    let textures: Vec<(String, egui::TextureHandle, [f32; 2])> = view
        .panels
        .iter()
        .map(|(caption, img)| {
            let bytes: Vec<u8> = img.rgba.iter().flatten().copied().collect();
            let ci = egui::ColorImage::from_rgba_unmultiplied([img.width as usize, img.height as usize], &bytes);
            let tex = ctx.load_texture(caption.clone(), ci, egui::TextureOptions::NEAREST);
            let scale = 200.0 / img.width.max(img.height) as f32;
            (caption.clone(), tex, [img.width as f32 * scale, img.height as f32 * scale])
        })
        .collect();
    let format = wgpu::TextureFormat::Rgba8Unorm;
    let mut renderer = egui_wgpu::Renderer::new(&gpu.device, format, egui_wgpu::RendererOptions::PREDICTABLE);
    let target = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some("debug view"),
        size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let target_view = target.create_view(&Default::default());
    let screen = egui_wgpu::ScreenDescriptor { size_in_pixels: [width, height], pixels_per_point: 1.0 };
    let input = |t: f64| egui::RawInput {
        screen_rect: Some(Rect::from_min_size(Pos2::ZERO, Vec2::new(width as f32, height as f32))),
        time: Some(t),
        ..Default::default()
    };
    let padded = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let download = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("debug view download"),
        size: padded as u64 * height as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    for pass_no in 0..2 {
        let mut out = ctx.run_ui(input(pass_no as f64), |root| ui(root, view, &textures));
        let jobs = ctx.tessellate(std::mem::take(&mut out.shapes), out.pixels_per_point);
        for (id, deltas) in &out.textures_delta.set {
            for delta in deltas {
                renderer.update_texture(&gpu.device, &gpu.queue, *id, delta);
            }
        }
        let mut enc = gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("debug view") });
        let cmds = renderer.update_buffers(&gpu.device, &gpu.queue, &mut enc, &jobs, &screen);
        {
            let mut pass = enc
                .begin_render_pass(&wgpu::RenderPassDescriptor {
                    label: Some("debug view"),
                    color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                        view: &target_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::WHITE),
                            store: wgpu::StoreOp::Store,
                        },
                    })],
                    depth_stencil_attachment: None,
                    timestamp_writes: None,
                    occlusion_query_set: None,
                    multiview_mask: None,
                })
                .forget_lifetime();
            renderer.render(&mut pass, &jobs, &screen);
        }
        for id in &out.textures_delta.free {
            renderer.free_texture(id);
        }
        out.textures_delta.clear();
        if pass_no == 1 {
            enc.copy_texture_to_buffer(
                wgpu::TexelCopyTextureInfo {
                    texture: &target,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                wgpu::TexelCopyBufferInfo {
                    buffer: &download,
                    layout: wgpu::TexelCopyBufferLayout {
                        offset: 0,
                        bytes_per_row: Some(padded),
                        rows_per_image: Some(height),
                    },
                },
                wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            );
        }
        gpu.submit(cmds.into_iter().chain([enc.finish()]));
    }
    let raw: Vec<u8> = crate::gpu::buffer::map_read(gpu, &download, "debug view")?;
    let mut rgba = Vec::with_capacity((width * height) as usize);
    for y in 0..height as usize {
        let row = &raw[y * padded as usize..y * padded as usize + width as usize * 4];
        rgba.extend(row.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]));
    }
    Ok(DebugImage { width, height, rgba })
}

/// Writes a debug image as PNG.
pub fn write_png(path: &std::path::Path, img: &DebugImage) -> Result<()> {
    let bytes: Vec<u8> = img.rgba.iter().flatten().copied().collect();
    image::save_buffer(path, &bytes, img.width, img.height, image::ExtendedColorType::Rgba8)
        .map_err(|e| Error::io(path, std::io::Error::other(e.to_string())))
}
