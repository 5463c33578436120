// Rasteriser for src/render/mesh.rs: one draw per object (instance_index = object slot), z-buffered.
// Pixel convention: OpenCV, the centre of pixel (u, v) is at image coordinates (u, v). wgpu samples the
// framebuffer pixel i at i + 0.5, so image u maps to NDC x = 2 (u + 0.5) / W − 1 (and y flips).
// Outputs per pixel: camera z in mm (0 = background), model-frame xyz in mm, the object's instance id
// (0 = background) and a Lambertian-shaded colour.

struct Camera {
    fx: f32, fy: f32, cx: f32, cy: f32,
    skew: f32, width: f32, height: f32, near_mm: f32,
    far_mm: f32, ambient: f32, _pad0: f32, _pad1: f32,
    light_dir_cam: vec4<f32>,  // unit vector towards the light, camera frame
}

struct Object {
    rt0: vec4<f32>,   // row 0 of R, t.x in w (mm)
    rt1: vec4<f32>,
    rt2: vec4<f32>,
    albedo: vec4<f32>, // rgb; w = 1 to use the mesh's vertex colours instead
    id: vec4<u32>,     // x = instance id
}

@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> objects: array<Object>;

struct VsIn {
    @location(0) pos_mm: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec3<f32>,
}

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) p_cam: vec3<f32>,
    @location(1) p_model: vec3<f32>,
    @location(2) n_cam: vec3<f32>,
    @location(3) color: vec3<f32>,
    @location(4) @interpolate(flat) id: u32,
}

@vertex
fn vs_main(v: VsIn, @builtin(instance_index) slot: u32) -> VsOut {
    let o = objects[slot];
    let p = vec4<f32>(v.pos_mm, 1.0);
    let pc = vec3<f32>(dot(o.rt0, p), dot(o.rt1, p), dot(o.rt2, p));
    let nc = vec3<f32>(dot(o.rt0.xyz, v.normal), dot(o.rt1.xyz, v.normal), dot(o.rt2.xyz, v.normal));
    // Homogeneous image coordinates: u·z = fx x + skew y + cx z, v·z = fy y + cy z.
    let uz = cam.fx * pc.x + cam.skew * pc.y + cam.cx * pc.z;
    let vz = cam.fy * pc.y + cam.cy * pc.z;
    var out: VsOut;
    out.clip = vec4<f32>(
        2.0 * (uz + 0.5 * pc.z) / cam.width - pc.z,
        pc.z - 2.0 * (vz + 0.5 * pc.z) / cam.height,
        cam.far_mm * (pc.z - cam.near_mm) / (cam.far_mm - cam.near_mm),
        pc.z,
    );
    out.p_cam = pc;
    out.p_model = v.pos_mm;
    out.n_cam = nc;
    out.color = select(o.albedo.rgb, v.color, o.albedo.w > 0.5);
    out.id = o.id.x;
    return out;
}

struct FsOut {
    @location(0) depth_mm: f32,
    @location(1) xyz_mm: vec4<f32>,
    @location(2) id: u32,
    @location(3) rgb: vec4<f32>,
}

@fragment
fn fs_main(f: VsOut) -> FsOut {
    // Flat normal from screen derivatives, used when the mesh has no vertex normals (n_cam = 0).
    let flat_n = cross(dpdx(f.p_cam), dpdy(f.p_cam));
    var n = f.n_cam;
    if dot(n, n) < 0.25 {
        n = flat_n;
    }
    n = normalize(n);
    if dot(n, f.p_cam) > 0.0 {
        n = -n;  // face the camera
    }
    let lambert = max(dot(n, cam.light_dir_cam.xyz), 0.0);
    let shade = cam.ambient + (1.0 - cam.ambient) * lambert;
    var out: FsOut;
    out.depth_mm = f.p_cam.z;
    out.xyz_mm = vec4<f32>(f.p_model, 1.0);
    out.id = f.id;
    out.rgb = vec4<f32>(clamp(f.color * shade, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
    return out;
}

// Depth-only batches (src/render/depth.rs): the same vertex stage, one R32Float target per pose (a layer of a
// texture array), camera z in mm. The depth written is the same interpolant fs_main writes.
@fragment
fn fs_depth(f: VsOut) -> @location(0) f32 {
    return f.p_cam.z;
}
