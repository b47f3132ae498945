//! File names of the checkpoint folders. A world-model folder holds [`CONFIG_FILE`] (its
//! config, which also says which backbone it is), [`MODEL_FILE`] (trainable parameters) and
//! [`BUFFERS_FILE`] (non-trainable buffers such as the MoE selection biases); while training
//! it also holds [`OPTIMIZER_FILE`], [`EMA_FILE`] and [`STATE_FILE`]. An evaluator folder is a
//! transformers folder ([`CONFIG_FILE`], [`MODEL_FILE`] or [`MODEL_INDEX_FILE`]) plus
//! [`HEADS_FILE`]; its LoRA adapter is a peft folder ([`ADAPTER_CONFIG_FILE`],
//! [`ADAPTER_MODEL_FILE`]).

/// The model's configuration (JSON).
pub const CONFIG_FILE: &str = "config.json";
/// Trainable parameters.
pub const MODEL_FILE: &str = "model.safetensors";
/// The index of a sharded transformers checkpoint.
pub const MODEL_INDEX_FILE: &str = "model.safetensors.index.json";
/// Non-trainable buffers of the world model.
pub const BUFFERS_FILE: &str = "buffers.safetensors";
/// Optimiser moments while training.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// Exponential moving average of the parameters.
pub const EMA_FILE: &str = "ema.safetensors";
/// Step counters and the data order of a resumable training run.
pub const STATE_FILE: &str = "train_state.json";
/// The evaluator's q / p / a heads.
pub const HEADS_FILE: &str = "heads.safetensors";
/// A peft LoRA adapter's configuration.
pub const ADAPTER_CONFIG_FILE: &str = "adapter_config.json";
/// A peft LoRA adapter's weights.
pub const ADAPTER_MODEL_FILE: &str = "adapter_model.safetensors";
