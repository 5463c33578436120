// requires: correspondence/batch.wgsl
// The hypothesis grid on the device (SurfEmb §4.4; f64 reference `correspondence::downsample`): per item, its
// network output (mask plane res², then res² × 12 queries, at `out_off` in `outputs`) pooled scale × scale with
// stride scale into side² cells: q̄ (mean query), P_mask = σ(mean logit), L⁺ = the 3×3 max (stride 1, pad 1, over
// cells) of the block max of log σ(ℓ), L⁻ the same for log σ(−ℓ). log σ is monotone, so the two maxima are
// log σ(max ℓ) and log σ(−min ℓ) over the up-to (3·scale)² pixels of the neighbouring blocks. One invocation per
// cell (grid x = cell tile of 64, y = item).

@group(0) @binding(0) var<storage, read> items: array<Item>;
@group(0) @binding(1) var<storage, read> outputs: array<f32>;
@group(0) @binding(2) var<storage, read_write> cells: array<Cell>;
@group(0) @binding(3) var<uniform> params: BatchParams;

// log(1 + x) for x ≥ 0 to a few ulps (Goldberg's trick: WGSL has no log1p).
fn log1p_pos(x: f32) -> f32 {
    let u = 1.0 + x;
    if u == 1.0 {
        return x;
    }
    return log(u) * (x / (u - 1.0));
}

fn log_sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        return -log1p_pos(exp(-x));
    }
    return x - log1p_pos(exp(x));
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let it = items[wg.y];
    let c = wg.x * 64u + lid;
    if c >= it.side * it.side {
        return;
    }
    let cx = c % it.side;
    let cy = c / it.side;
    let s = it.scale;
    let res = it.res;
    let area = f32(s * s);
    // The block's mean logit and mean query (sums in row-major pixel order, as the reference).
    var sum_l = 0.0;
    var q0 = vec4<f32>(0.0);
    var q1 = vec4<f32>(0.0);
    var q2 = vec4<f32>(0.0);
    for (var dy = 0u; dy < s; dy++) {
        for (var dx = 0u; dx < s; dx++) {
            let p = (cy * s + dy) * res + cx * s + dx;
            sum_l += outputs[it.out_off + p];
            let qb = it.out_off + res * res + p * 12u;
            q0 += vec4<f32>(outputs[qb], outputs[qb + 1u], outputs[qb + 2u], outputs[qb + 3u]);
            q1 += vec4<f32>(outputs[qb + 4u], outputs[qb + 5u], outputs[qb + 6u], outputs[qb + 7u]);
            q2 += vec4<f32>(outputs[qb + 8u], outputs[qb + 9u], outputs[qb + 10u], outputs[qb + 11u]);
        }
    }
    // The extreme logits over the 3×3 neighbouring cells' blocks (clipped to the grid).
    var hi = -3.4e38;
    var lo = 3.4e38;
    let y0 = select(cy - 1u, 0u, cy == 0u);
    let x0 = select(cx - 1u, 0u, cx == 0u);
    let y1 = min(cy + 2u, it.side);
    let x1 = min(cx + 2u, it.side);
    for (var py = y0 * s; py < y1 * s; py++) {
        for (var px = x0 * s; px < x1 * s; px++) {
            let l = outputs[it.out_off + py * res + px];
            hi = max(hi, l);
            lo = min(lo, l);
        }
    }
    var cell: Cell;
    cell.q[0] = q0 / area;
    cell.q[1] = q1 / area;
    cell.q[2] = q2 / area;
    let mean_l = sum_l / area;
    cell.l_plus = log_sigmoid(hi);
    cell.l_minus = log_sigmoid(-lo);
    cell.p_mask = 1.0 / (1.0 + exp(-mean_l));
    cell._pad0 = 0.0;
    cells[it.cell_off + c] = cell;
}
