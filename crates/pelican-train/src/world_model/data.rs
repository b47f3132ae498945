//! Training data: clips already encoded by the tokenizer (encode once, train many epochs).
//!
//! File format (safetensors): `latents [N, C_z, T_lat, H, W]` f32, optional
//! `actions [N, 1 + 4 (T_lat - 1), action_dim]` f32, optional `action_video [N, C_z, T_lat, H,
//! W]` f32 (the rendered action videos through the same tokenizer), `tasks [N]` u32.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use pelican_models::tokenizer::VideoTokenizer;
use pelican_models::world_model::error::{Result, WorldModelError, input_err};
use pelican_models::world_model::{ActionConditions, TextInput};

#[derive(Clone, Debug)]
pub struct LatentDataset {
    pub latents: Tensor,
    pub actions: Option<Tensor>,
    pub action_video: Option<Tensor>,
    pub tasks: Vec<u32>,
}

impl LatentDataset {
    /// Check shapes agree across fields.
    pub fn new(
        latents: Tensor,
        actions: Option<Tensor>,
        action_video: Option<Tensor>,
        tasks: Vec<u32>,
    ) -> Result<Self> {
        let (n, _, t, _, _) = latents
            .dims5()
            .map_err(|_| input_err("latents", "expected [N, C, T, H, W]"))?;
        if tasks.len() != n {
            return Err(input_err(
                "tasks",
                format!("{} task ids for {n} clips", tasks.len()),
            ));
        }
        if let Some(a) = &actions {
            let (an, af, _) = a
                .dims3()
                .map_err(|_| input_err("actions", "expected [N, F, A]"))?;
            if an != n || af != 1 + 4 * (t - 1) {
                return Err(input_err(
                    "actions",
                    format!(
                        "shape {:?}; expected [{n}, {}, A]",
                        a.dims(),
                        1 + 4 * (t - 1)
                    ),
                ));
            }
        }
        if let Some(v) = &action_video
            && v.dims() != latents.dims()
        {
            return Err(input_err(
                "action_video",
                format!("shape {:?} != latents {:?}", v.dims(), latents.dims()),
            ));
        }
        Ok(Self {
            latents,
            actions,
            action_video,
            tasks,
        })
    }

    /// Encode raw clips once with `tokenizer`: `videos`/`action_videos` `[N, 3, F, H, W]`.
    pub fn from_videos(
        tokenizer: &dyn VideoTokenizer,
        videos: &Tensor,
        action_videos: Option<&Tensor>,
        actions: Option<Tensor>,
        tasks: Vec<u32>,
    ) -> Result<Self> {
        let latents = tokenizer.encode(videos)?;
        let action_video = action_videos.map(|v| tokenizer.encode(v)).transpose()?;
        Self::new(latents, actions, action_video, tasks)
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }

    pub fn latent_frames(&self) -> usize {
        self.latents.dims()[2]
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let mut t = HashMap::new();
        t.insert("latents".to_string(), self.latents.clone());
        if let Some(a) = &self.actions {
            t.insert("actions".to_string(), a.clone());
        }
        if let Some(v) = &self.action_video {
            t.insert("action_video".to_string(), v.clone());
        }
        t.insert(
            "tasks".to_string(),
            Tensor::new(self.tasks.as_slice(), &Device::Cpu)?,
        );
        candle_core::safetensors::save(&t, path)?;
        Ok(())
    }

    pub fn load(path: &Path, device: &Device) -> Result<Self> {
        if !path.exists() {
            return Err(WorldModelError::Io {
                path: path.into(),
                source: std::io::Error::from(std::io::ErrorKind::NotFound),
            });
        }
        let mut t = candle_core::safetensors::load(path, device)?;
        let latents = t
            .remove("latents")
            .ok_or_else(|| WorldModelError::Checkpoint {
                path: path.into(),
                reason: "missing `latents`".into(),
            })?;
        let tasks = match t.remove("tasks") {
            Some(x) => x.to_dtype(DType::U32)?.to_vec1::<u32>()?,
            None => vec![0; latents.dims().first().copied().unwrap_or(0)],
        };
        Self::new(
            latents.to_dtype(DType::F32)?,
            t.remove("actions"),
            t.remove("action_video"),
            tasks,
        )
    }

    /// Gather clips `idx` into a batch.
    pub fn batch(&self, idx: &[usize]) -> Result<(Tensor, ActionConditions, TextInput)> {
        let dev = self.latents.device();
        let ids = Tensor::new(
            idx.iter().map(|&i| i as u32).collect::<Vec<_>>().as_slice(),
            dev,
        )?;
        let sel = |t: &Tensor| t.index_select(&ids, 0);
        Ok((
            sel(&self.latents)?,
            ActionConditions {
                values: self.actions.as_ref().map(sel).transpose()?,
                video_latents: self.action_video.as_ref().map(sel).transpose()?,
            },
            TextInput::Tasks(idx.iter().map(|&i| self.tasks[i]).collect()),
        ))
    }
}
