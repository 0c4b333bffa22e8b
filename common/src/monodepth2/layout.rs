//! Monodepth2's state dicts, entry by entry in the order `state_dict()` lists them, with the variable of ours
//! each one holds: the `ResnetEncoder` (torchvision's resnet18 wrapped as `encoder.`, its unused `fc`
//! classifier included), the `DepthDecoder` (its `nn.ModuleList` `decoder.N`: upconv(4,0), upconv(4,1), …,
//! upconv(0,1), then dispconv(0..3)), and the pose network (`PoseDecoder`'s `net.0`–`net.3`).
//!
//! Our variables have torchvision's names under `encoder.`/`pose_encoder.`, Monodepth2's block names under
//! `depth.`/`sigma.` (`upconv_4_0.conv.conv.weight`, `outconv_0.conv.weight`) and `pose.squeeze`/`pose_0..2`.

/// Monodepth2's `num_ch_enc` for ResNet18.
pub const NUM_CH_ENC: [usize; 5] = [64, 64, 128, 256, 512];
/// Monodepth2's `num_ch_dec`.
pub const NUM_CH_DEC: [usize; 5] = [16, 32, 64, 128, 256];
/// torchvision's ImageNet classifier, kept in Monodepth2's encoder state dict though the depth network never
/// uses it.
pub const FC_CLASSES: usize = 1000;

/// What an entry of a Monodepth2 state dict holds.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// One of our variables, by name.
    Var(String),
    /// BatchNorm's `num_batches_tracked` (int64 scalar), which we do not keep.
    BatchesTracked,
    /// torchvision's `fc` classifier, which we do not have.
    Classifier,
}

/// One entry: Monodepth2's name, its shape, and where its value comes from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Entry {
    pub name: String,
    pub shape: Vec<usize>,
    pub source: Source,
}

fn var(name: String, shape: &[usize], ours: String) -> Entry {
    Entry {
        name,
        shape: shape.to_vec(),
        source: Source::Var(ours),
    }
}

/// BatchNorm2d's five entries under `theirs`/`ours`.
fn batch_norm(out: &mut Vec<Entry>, theirs: &str, ours: &str, c: usize) {
    for p in ["weight", "bias", "running_mean", "running_var"] {
        out.push(var(format!("{theirs}.{p}"), &[c], format!("{ours}.{p}")));
    }
    out.push(Entry {
        name: format!("{theirs}.num_batches_tracked"),
        shape: Vec::new(),
        source: Source::BatchesTracked,
    });
}

/// `ResnetEncoder(18)`'s state dict (`encoder.` + torchvision's resnet18), for `input_frames` stacked frames
/// (1: the depth encoder; 2: the pose encoder), mapped onto our encoder under `ours` (`encoder` or
/// `pose_encoder`).
pub fn encoder(ours: &str, input_frames: usize) -> Vec<Entry> {
    let mut out = Vec::new();
    let t = |n: &str| format!("encoder.{n}");
    let o = |n: &str| format!("{ours}.{n}");
    let c = NUM_CH_ENC;
    out.push(var(
        t("conv1.weight"),
        &[c[0], 3 * input_frames, 7, 7],
        o("conv1.weight"),
    ));
    batch_norm(&mut out, &t("bn1"), &o("bn1"), c[0]);
    let mut c_in = c[0];
    for (layer, &c_out) in c.iter().enumerate().skip(1) {
        for block in 0..2 {
            let b = format!("layer{layer}.{block}");
            let block_in = if block == 0 { c_in } else { c_out };
            out.push(var(
                t(&format!("{b}.conv1.weight")),
                &[c_out, block_in, 3, 3],
                o(&format!("{b}.conv1.weight")),
            ));
            batch_norm(
                &mut out,
                &t(&format!("{b}.bn1")),
                &o(&format!("{b}.bn1")),
                c_out,
            );
            out.push(var(
                t(&format!("{b}.conv2.weight")),
                &[c_out, c_out, 3, 3],
                o(&format!("{b}.conv2.weight")),
            ));
            batch_norm(
                &mut out,
                &t(&format!("{b}.bn2")),
                &o(&format!("{b}.bn2")),
                c_out,
            );
            if block == 0 && layer > 1 {
                out.push(var(
                    t(&format!("{b}.downsample.0.weight")),
                    &[c_out, c_in, 1, 1],
                    o(&format!("{b}.downsample.0.weight")),
                ));
                batch_norm(
                    &mut out,
                    &t(&format!("{b}.downsample.1")),
                    &o(&format!("{b}.downsample.1")),
                    c_out,
                );
            }
        }
        c_in = c_out;
    }
    out.push(Entry {
        name: t("fc.weight"),
        shape: vec![FC_CLASSES, c[4]],
        source: Source::Classifier,
    });
    out.push(Entry {
        name: t("fc.bias"),
        shape: vec![FC_CLASSES],
        source: Source::Classifier,
    });
    out
}

/// `DepthDecoder(num_ch_enc, scales=range(4))`'s state dict, mapped onto our decoder under `ours` (`depth`
/// for disparity, `sigma` for log σ, which has the same layout).
pub fn depth_decoder(ours: &str) -> Vec<Entry> {
    let mut out = Vec::new();
    let (enc, dec) = (NUM_CH_ENC, NUM_CH_DEC);
    let mut k = 0;
    for i in (0..5).rev() {
        for j in 0..2 {
            let c_in = match j {
                0 if i == 4 => enc[4],
                0 => dec[i + 1],
                _ if i > 0 => dec[i] + enc[i - 1],
                _ => dec[i],
            };
            for (p, shape) in [("weight", vec![dec[i], c_in, 3, 3]), ("bias", vec![dec[i]])] {
                out.push(var(
                    format!("decoder.{k}.conv.conv.{p}"),
                    &shape,
                    format!("{ours}.upconv_{i}_{j}.conv.conv.{p}"),
                ));
            }
            k += 1;
        }
    }
    for (s, &c_s) in dec.iter().enumerate().take(4) {
        for (p, shape) in [("weight", vec![1, c_s, 3, 3]), ("bias", vec![1])] {
            out.push(var(
                format!("decoder.{k}.conv.{p}"),
                &shape,
                format!("{ours}.outconv_{s}.conv.{p}"),
            ));
        }
        k += 1;
    }
    out
}

/// `PoseDecoder(num_ch_enc, num_input_features=1, num_frames_to_predict_for=2)`'s state dict (the
/// `separate_resnet` pose network), mapped onto our `pose.` decoder.
pub fn pose_decoder() -> Vec<Entry> {
    let layers: [(&str, [usize; 4]); 4] = [
        ("squeeze", [256, NUM_CH_ENC[4], 1, 1]),
        ("pose_0", [256, 256, 3, 3]),
        ("pose_1", [256, 256, 3, 3]),
        ("pose_2", [12, 256, 1, 1]),
    ];
    let mut out = Vec::new();
    for (k, (ours, shape)) in layers.iter().enumerate() {
        out.push(var(
            format!("net.{k}.weight"),
            shape,
            format!("pose.{ours}.weight"),
        ));
        out.push(var(
            format!("net.{k}.bias"),
            &shape[..1],
            format!("pose.{ours}.bias"),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoder_is_torchvisions_resnet18_under_encoder() {
        let e = encoder("encoder", 1);
        // conv1 + bn1 (5), 8 blocks × (2 convs + 2 × 5 bn), 3 downsamples × (1 + 5), fc (2).
        assert_eq!(e.len(), 1 + 5 + 8 * 12 + 3 * 6 + 2);
        assert_eq!(e[0].name, "encoder.conv1.weight");
        assert_eq!(e[5].name, "encoder.bn1.num_batches_tracked");
        assert_eq!(e[6].name, "encoder.layer1.0.conv1.weight");
        let ds = e
            .iter()
            .find(|x| x.name == "encoder.layer2.0.downsample.0.weight")
            .unwrap();
        assert_eq!(ds.shape, [128, 64, 1, 1]);
        assert_eq!(
            ds.source,
            Source::Var("encoder.layer2.0.downsample.0.weight".into())
        );
        assert_eq!(e[e.len() - 2].name, "encoder.fc.weight");
        // 11,689,512 parameters of torchvision's resnet18, counted without num_batches_tracked.
        let params: usize = e
            .iter()
            .filter(|x| !x.name.ends_with("running_mean") && !x.name.ends_with("running_var"))
            .map(|x| x.shape.iter().product::<usize>())
            .sum::<usize>()
            - 20; // the 20 num_batches_tracked scalars
        assert_eq!(params, 11_689_512);
        assert_eq!(encoder("pose_encoder", 2)[0].shape, [64, 6, 7, 7]);
    }

    #[test]
    fn decoder_is_the_module_list_in_monodepth2s_order() {
        let d = depth_decoder("depth");
        assert_eq!(d.len(), 2 * 14);
        // decoder.0 = upconv(4, 0): 512 -> 256; decoder.1 = upconv(4, 1): 256 + 256 -> 256
        assert_eq!(d[0].name, "decoder.0.conv.conv.weight");
        assert_eq!(d[0].shape, [256, 512, 3, 3]);
        assert_eq!(
            d[0].source,
            Source::Var("depth.upconv_4_0.conv.conv.weight".into())
        );
        assert_eq!(d[2].shape, [256, 512, 3, 3]);
        assert_eq!(
            d[2].source,
            Source::Var("depth.upconv_4_1.conv.conv.weight".into())
        );
        // decoder.9 = upconv(0, 1): 16 -> 16 (no skip at scale 0)
        assert_eq!(d[18].name, "decoder.9.conv.conv.weight");
        assert_eq!(d[18].shape, [16, 16, 3, 3]);
        // decoder.10..13 = dispconv(0..3)
        assert_eq!(d[20].name, "decoder.10.conv.weight");
        assert_eq!(d[20].shape, [1, 16, 3, 3]);
        assert_eq!(d[26].name, "decoder.13.conv.weight");
        assert_eq!(
            d[26].source,
            Source::Var("depth.outconv_3.conv.weight".into())
        );
        assert_eq!(d[26].shape, [1, 128, 3, 3]);
        assert_eq!(pose_decoder()[6].shape, [12, 256, 1, 1]);
    }
}
